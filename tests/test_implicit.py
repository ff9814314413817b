"""Implicit shifting core and the niips / lniips / ips_diagonal plugins (issue 4)."""
import numpy as np
import pytest

from shiftbench import kernels
from shiftbench.implicit import assemble, cg, increment_scale
from shiftbench.sph.kernel_sums import grad_concentration
from shiftbench_cases.oscillating_droplet import OscillatingDroplet
from shiftbench_plugins.ips_diagonal import IPSDiagonal
from shiftbench_plugins.lniips import LNIIPS
from shiftbench_plugins.niips import NIIPS

from conftest import lattice_state, make_context, neighbors_of, square_patch

DX = 0.01
H = 1.5 * DX
DT = H / 15.0


def dense_ht(pos, rows, h):
    """Ht = [-H(x_i - x_j)] over rows, straight from docs/equations.md §6.1 (2x2 blocks, dense)."""
    m = rows.size
    out = np.zeros((2 * m, 2 * m))
    for a, i in enumerate(rows):
        for b, j in enumerate(rows):
            rx, ry = pos[:, i] - pos[:, j]
            hxx, hxy, hyy = kernels.hessian(rx, ry, h)
            out[2 * a:2 * a + 2, 2 * b:2 * b + 2] = -np.array([[hxx, hxy], [hxy, hyy]])
    return out


def to_dense(indptr, indices, data, m):
    out = np.zeros((2 * m, 2 * m))
    for a in range(m):
        for b in range(indptr[a], indptr[a + 1]):
            c = indices[b]
            xx, xy, yy = data[b]
            out[2 * a:2 * a + 2, 2 * c:2 * c + 2] += [[xx, xy], [xy, yy]]
    return out


@pytest.fixture
def jittered():
    pos = square_patch(14, DX, jitter=0.1, seed=7)
    return pos, lattice_state(pos, dx=DX)


def test_operator_matches_formula_and_is_spd(jittered):
    pos, state = jittered
    nl = neighbors_of(pos, H, skin=0.3 * DX)
    rows = np.flatnonzero((np.abs(pos) < 5 * DX).all(axis=0))
    indptr, indices, data = assemble(pos, nl, H, rows)
    ht = to_dense(indptr, indices, data, rows.size)
    np.testing.assert_allclose(ht, dense_ht(pos, rows, H), rtol=1e-12, atol=1e-9 * np.abs(ht).max())
    assert np.allclose(ht, ht.T, rtol=0, atol=1e-12 * np.abs(ht).max())
    eig = np.linalg.eigvalsh(ht)
    beta = -kernels.d2w(0.0, H)
    print(f"Ht spectrum / beta: [{eig.min() / beta:.3f}, {eig.max() / beta:.3f}]")
    assert eig.min() > 0.05 * beta
    # K = Ht D_V: the non-symmetric operator of docs/equations.md §6.1 for non-uniform volumes
    vol = np.random.default_rng(0).uniform(0.8, 1.2, rows.size) * DX ** 2
    k = ht * np.repeat(vol, 2)[None, :]
    assert k[0, 0] == pytest.approx(vol[0] * beta)


def test_cg_solves_the_system(jittered):
    pos, state = jittered
    nl = neighbors_of(pos, H)
    rows = np.flatnonzero((np.abs(pos) < 5 * DX).all(axis=0))
    indptr, indices, data = assemble(pos, nl, H, rows)
    rhs = np.random.default_rng(1).normal(size=(rows.size, 2))
    x, it, res = cg(indptr, indices, data, rhs, 1e-10, 500)
    expected = np.linalg.solve(to_dense(indptr, indices, data, rows.size), rhs.ravel())
    np.testing.assert_allclose(x.ravel(), expected, rtol=1e-7, atol=1e-9 * np.abs(expected).max())
    assert res <= 1e-10 and 5 < it < 100


def test_increment_scale_clamps_per_particle():
    s = np.array([[0.0, 0.03, 0.0], [0.0, 0.0, 0.0]])
    d = np.array([[0.01, 0.04, 0.1], [0.0, 0.0, 0.0]])
    lam = increment_scale(s, d, 0.05)
    assert lam[0] == 1.0 and lam[1] == pytest.approx(0.5) and lam[2] == pytest.approx(0.5)


def static_problem(sigma, n_side=26, seed=11):
    """Jittered lattice; a 3-layer outer band (> 2h) is pinned so the inside is a true
    interior. Returns (state, pinned mask)."""
    pos = square_patch(n_side, DX, jitter=sigma, seed=seed)
    state = lattice_state(pos, dx=DX)
    ij = np.round(square_patch(n_side, DX) / DX + (n_side - 1) / 2).astype(int)
    band = 3
    wall = ((ij < band) | (ij >= n_side - band)).any(axis=0)
    return state, wall


def linf_inside(state, wall):
    nl = neighbors_of(state.pos, H)
    rows = np.flatnonzero(~wall)
    g = np.empty((2, rows.size))
    grad_concentration(state.data[0], state.data[1], state.volume, nl.ptr, nl.idx, nl.period,
                       nl.wall_terms, H, rows, g)
    return float(H * np.hypot(*g).max())


@pytest.mark.parametrize("cls,limit", [(NIIPS, 6), (LNIIPS, 6), (IPSDiagonal, 20)])
def test_static_convergence_from_jitter(cls, limit):
    """sigma = 0.1 dx, no cap: L_inf(h |grad C|) < 0.01 inside within `limit` outer iterations."""
    state, wall = static_problem(0.1)
    # the pinned frame counts as free surface (conftest.make_context): the literal treatment
    # asks for grad C = 0 right up to it, as this static problem needs
    shifter = cls(cap=0.0, max_outer=limit, free_surface="literal")
    shifter.setup(OscillatingDroplet(dx=DX), None)
    before = linf_inside(state, wall)
    res = shifter.shift(state, make_context(state, H, DX, DT, skin=0.5 * DX, wall=wall))
    state.data[0:2] += res.displacement
    after = linf_inside(state, wall)
    print(f"{cls.name}: L_inf {before:.3f} -> {after:.4f} in {res.iterations} outer iterations, "
          f"{res.extra['cg_iterations']:.0f} CG iterations")
    assert np.all(res.displacement[:, wall] == 0.0)
    assert after < 0.01 and res.iterations <= limit


def test_lniips_flags_only_the_disordered_patch_and_matches_dense_solve():
    pos = square_patch(30, DX)
    centre = np.hypot(*pos) < 2.5 * DX
    pos[:, centre] += np.random.default_rng(4).normal(0, 0.1 * DX, (2, centre.sum()))
    state = lattice_state(np.ascontiguousarray(pos), dx=DX)
    ij = np.round(square_patch(30, DX) / DX + 14.5).astype(int)
    wall = ((ij < 3) | (ij >= 27)).any(axis=0)
    shifter = LNIIPS(cap=0.0, max_outer=1, cg_rtol=1e-12, free_surface="literal")
    shifter.setup(OscillatingDroplet(dx=DX), None)
    ctx = make_context(state, H, DX, DT, skin=0.5 * DX, wall=wall)
    res = shifter.shift(state, ctx)
    flagged = np.flatnonzero(res.flagged)
    # every flagged particle lies within 2h (plus the triggers' reach) of the disordered patch
    dist = np.hypot(*(pos[:, flagged, None] - pos[:, None, centre])).min(axis=1)
    assert dist.max() < 2 * H + 2 * H + 1e-12
    assert centre.sum() <= flagged.size < 0.2 * state.n
    # dense reference: K d = -grad C on the flagged set, grad C from all particles
    nl = neighbors_of(pos, H)
    g = np.empty((2, flagged.size))
    grad_concentration(pos[0], pos[1], state.volume, nl.ptr, nl.idx, nl.period,
                       nl.wall_terms, H, flagged, g)
    ht = dense_ht(pos, flagged, H)
    d = np.linalg.solve(ht, -g.T.ravel()).reshape(-1, 2).T / state.volume[flagged]
    np.testing.assert_allclose(res.displacement[:, flagged], d, rtol=1e-6, atol=1e-9 * DX)
    untouched = np.setdiff1d(np.arange(state.n), flagged)
    assert np.all(res.displacement[:, untouched] == 0.0)


def test_cap_bounds_accumulated_shift():
    state, wall = static_problem(0.25, n_side=20)
    for mode in ("particle", "global"):
        shifter = NIIPS(cap=0.05, cap_mode=mode)
        shifter.setup(OscillatingDroplet(dx=DX), None)
        res = shifter.shift(state, make_context(state, H, DX, DT, skin=0.5 * DX, wall=wall))
        mag = np.hypot(*res.displacement)
        assert mag.max() <= 0.05 * DX * (1 + 1e-9)
        assert mag.max() >= 0.05 * DX * (1 - 1e-9)  # sigma = 0.25 dx needs more than the cap


def test_an_inner_particle_next_to_the_surface_is_not_in_the_surface_layer():
    """free_surface=reference reads the half-plane gradient at a particle's layer below the
    surface: a non-surface particle closer than dx/2 to a surface particle (one that has moved
    towards it) is in layer 1, never layer 0, the surface layer's own gradient."""
    from shiftbench.geometry import lattice_disk
    from shiftbench.implicit import _depth_layers
    from shiftbench.sph.surface import detect_surface
    dx = 0.05
    pos = np.ascontiguousarray(lattice_disk(1.0, dx))
    state = lattice_state(pos, dx=dx)
    nl = neighbors_of(pos, 1.5 * dx)
    surface = detect_surface(state, nl, 1.5 * dx)
    near = np.flatnonzero(surface.near)
    fs = np.flatnonzero(surface.free_surface)
    i = near[0]
    j = fs[np.argmin(np.hypot(*(pos[:, fs] - pos[:, [i]])))]
    pos[:, i] = pos[:, j] + 0.4 * dx * (pos[:, i] - pos[:, j]) / np.hypot(*(pos[:, i] - pos[:, j]))
    nl = neighbors_of(pos, 1.5 * dx)
    depth = _depth_layers(pos, nl, dx, surface.free_surface, surface.near)
    assert depth[i] == 1
    assert (depth[surface.near] >= 1).all() and (depth[surface.free_surface] == 0).all()


@pytest.mark.parametrize("cls", [NIIPS, LNIIPS])
def test_outer_loop_lowers_linf_and_says_why_it_stopped(cls):
    """On a jittered interior patch every outer iteration lowers L_inf until the threshold
    stops the loop; each call names exactly one reason."""
    from shiftbench.implicit import STOP_REASONS
    state, wall = static_problem(0.1)
    shifter = cls(cap=0.0, max_outer=20, free_surface="literal")
    shifter.setup(OscillatingDroplet(dx=DX), None)
    res = shifter.shift(state, make_context(state, H, DX, DT, skin=0.5 * DX, wall=wall))
    reasons = [r for r in STOP_REASONS if res.extra[f"stop_{r}"] == 1.0]
    assert reasons == ["threshold"]
    assert res.extra["linf_after"] < shifter.threshold < res.extra["linf_before"]
    assert res.iterations >= 2 and 0 < res.extra["over_threshold_fraction"] < 1


def test_the_cap_ends_the_loop():
    """Algorithm 1's cap stops the loop; the increment that would cross it is clamped for the
    particles concerned (cap_mode = particle, the default) or scaled as one (global)."""
    for mode in ("particle", "global"):
        state, wall = static_problem(0.25, n_side=20)
        shifter = NIIPS(cap=0.05, cap_mode=mode)
        shifter.setup(OscillatingDroplet(dx=DX), None)
        res = shifter.shift(state, make_context(state, H, DX, DT, skin=0.5 * DX, wall=wall))
        assert res.extra["stop_cap"] == 1.0
        assert np.hypot(*res.displacement).max() == pytest.approx(0.05 * DX, rel=1e-9)
    assert NIIPS().cap_mode == "particle"
