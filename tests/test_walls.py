"""Solid walls: the neighbour lists with wall particles, kernel sums that see them, the
Adami extrapolation, and a still pool that must stay still (docs/equations.md §9)."""
import numpy as np
import pytest

from shiftbench.api import ParticleState, ShiftContext, WallParticles
from shiftbench.neighbors import NeighborList, build_csr
from shiftbench.simulation import Simulation, force_columns
from shiftbench.spec import RunSpec, build_components
from shiftbench.sph.kernel_sums import kernel_sums
from shiftbench.sph.surface import detect_surface

DX = 0.01
H = 1.5 * DX


def walled_lattice(n_side=20, layers=3, jitter=0.0, seed=0):
    """A square of fluid at rest on the lattice inside a box of `layers` wall rows."""
    i, j = np.meshgrid(np.arange(-layers, n_side + layers), np.arange(-layers, n_side + layers))
    pos = np.stack([(i.ravel() + 0.5) * DX, (j.ravel() + 0.5) * DX])
    wall = ((i < 0) | (i >= n_side) | (j < 0) | (j >= n_side)).ravel()
    fluid = pos[:, ~wall]
    if jitter:
        fluid = fluid + np.random.default_rng(seed).uniform(-jitter, jitter, fluid.shape) * DX
    data = np.zeros((5, fluid.shape[1]))
    data[0:2] = fluid
    data[4] = 1000.0
    walls = WallParticles(pos[:, wall], np.zeros(int(wall.sum())), ("box",),
                          np.full(int(wall.sum()), 1000.0 * DX * DX), 1000.0)
    return ParticleState(np.ascontiguousarray(data), np.full(fluid.shape[1], 1000.0 * DX * DX),
                         walls)


def pairs(a, b, radius, same):
    d = np.hypot(a[0][:, None] - b[0][None, :], a[1][:, None] - b[1][None, :])
    hit = d < radius
    if same:
        np.fill_diagonal(hit, False)
    return {(int(p), int(q)) for p, q in zip(*np.nonzero(hit))}


def test_fluid_and_wall_lists_equal_brute_force():
    state = walled_lattice(12, jitter=0.3, seed=1)
    radius = 2 * H + 0.5 * DX
    nl = NeighborList(2 * H, 0.5 * DX).rebuild(state.pos, state.walls)
    f, w = state.pos, state.walls.pos

    def listed(ptr, idx):
        return {(i, int(j)) for i in range(ptr.shape[0] - 1) for j in idx[ptr[i]:ptr[i + 1]]}

    assert listed(nl.ptr, nl.idx) == pairs(f, f, radius, True)
    assert listed(nl.wall_ptr, nl.wall_idx) == pairs(f, w, radius, False)
    assert listed(nl.fluid_ptr, nl.fluid_idx) == pairs(w, f, radius, False)


def test_without_walls_the_list_is_the_plain_search():
    state = walled_lattice(12, jitter=0.3, seed=2)
    nl = NeighborList(2 * H, 0.5 * DX).rebuild(state.pos)
    ptr, idx = build_csr(state.pos[0], state.pos[1], 2 * H + 0.5 * DX, np.zeros(4))
    assert np.array_equal(nl.ptr, ptr) and np.array_equal(nl.idx, idx)
    assert nl.wall_terms is None


def test_walls_complete_the_support():
    """Fluid next to a wall has C = 1 and grad C = 0 as in the bulk; without the walls the
    same particles look like a free surface (what the zero-shift conformance check relies on)."""
    state = walled_lattice(20)
    nl = NeighborList(2 * H, 0.0).rebuild(state.pos, state.walls)
    c, gradc, _, lam = kernel_sums(state, nl, H)
    assert np.abs(c - c.mean()).max() < 1e-12 and np.abs(H * gradc).max() < 1e-12
    assert lam.min() > 0.99
    bare = NeighborList(2 * H, 0.0).rebuild(state.pos)
    c_bare, gradc_bare, _, _ = kernel_sums(ParticleState(state.data, state.mass), bare, H)
    assert c_bare.min() < 0.8 * c.mean() and np.abs(H * gradc_bare).max() > 0.1


def test_no_shift_of_fluid_at_rest_in_a_walled_box_but_without_walls(registry):
    """delta_plus leaves the walled lattice alone, and moves its edge once the walls are gone."""
    shifter = registry.get("shifters", "delta_plus")()

    class Case:
        dx, h = DX, H
    shifter.setup(Case(), None)

    def max_shift(state):
        nl = NeighborList(2 * H, 0.5 * DX).rebuild(state.pos, state.walls)
        ctx = ShiftContext(state, nl, h=H, dx=DX, dt=H / 15.0, t=0.0, step=1, c0=15.0,
                           rho0=1000.0, u_ref=1.0, surface_detector=detect_surface)
        return np.hypot(*shifter.shift(state, ctx).displacement).max() / DX

    state = walled_lattice(20)
    assert max_shift(state) < 1e-12
    assert max_shift(ParticleState(state.data, state.mass)) > 1e-3


def test_wall_pressure_is_the_hydrostatic_extrapolation(registry):
    """Adami's p_w under a pool at rest is rho0 g (H - y_w) at t = 0, to 0.1 %."""
    case, solver, shifter = build_components(
        registry, RunSpec("hydrostatic_tank", "no_shifting", case_params={"dx": 0.05}))
    sim = Simulation(case, solver, shifter)
    m = case.measure(sim.state, 0.0, sim.measure_context())
    assert m["wall_pressure_error"] < 1e-3


SHIFTERS = ["no_shifting", "delta_plus", "niips", "lniips", "ips_diagonal"]


def _pool_after_two_seconds(registry, name, **shifter_params):
    """The still pool (dx = 0.05) run for 2 s under a shifter: the case's metrics at the end."""
    case, solver, shifter = build_components(registry, RunSpec(
        "hydrostatic_tank", name, case_params={"dx": 0.05, "t_end": 2.0},
        shifter_params=shifter_params))
    sim = Simulation(case, solver, shifter)
    while sim.t < case.t_end - 1e-12:
        sim.advance(min(sim.dt, case.t_end - sim.t))
    return case.measure(sim.state, sim.t, sim.measure_context())


@pytest.mark.parametrize("name", SHIFTERS)
def test_still_pool_stays_in_its_tank(registry, name, record_property):
    """Hydrostatic tank for 2 s: no fluid inside a wall, the wall pressure within 5 % of
    rho0 g (H - y), the surface within 0.2 dx of flat; without shifting the pool stays at
    rest (max speed below 1 % of sqrt(g H), surface within 0.05 dx). How far a shifter
    sets the pool in motion is a measurement (max_speed_ratio, recorded with the test and
    tabulated in cases/hydrostatic_tank/README.md), not a pass/fail criterion."""
    m = _pool_after_two_seconds(registry, name)
    record_property("max_speed_ratio", m["max_speed_ratio"])
    assert m["fluid_in_walls"] == 0
    assert m["wall_pressure_error"] < 0.05
    assert m["surface_height_spread"] < 0.2
    if name == "no_shifting":
        assert m["max_speed_ratio"] < 0.01
        assert m["surface_height_spread"] < 0.05


def _pool_shift_at_rest(registry, name, **params):
    case, solver, shifter = build_components(registry, RunSpec(
        "hydrostatic_tank", name, case_params={"dx": 0.05}, shifter_params=params))
    sim = Simulation(case, solver, shifter)
    st = sim.state
    ctx = ShiftContext(st, solver.neighbors(st), h=case.h, dx=case.dx, dt=sim.dt, t=0.0, step=1,
                       c0=case.c0, rho0=case.rho0, u_ref=case.U, surface_detector=detect_surface)
    return shifter.shift(st, ctx).displacement / case.dx


@pytest.mark.parametrize("name", ["lniips", "niips"])
def test_reference_projected_at_walls_leaves_the_pool_at_rest(registry, name):
    """On the pool's initial lattice the half-plane reference of free_surface = reference
    cancels the truncation gradient everywhere except where the surface meets a side wall:
    there the wall above the water line fills part of the 'air' half of the support and the
    reference over-corrects (19 particles shifted by up to the cap, 0.05 dx, checked here).
    With reference_at_walls = project nothing moves, and the pool stays still for 2 s."""
    default = _pool_shift_at_rest(registry, name, free_surface="reference")
    assert np.count_nonzero(np.hypot(*default) > 0.01) >= 4
    dr = _pool_shift_at_rest(registry, name, free_surface="reference", reference_at_walls="project")
    assert np.abs(dr).max() < 1e-9
    if name == "lniips":
        m = _pool_after_two_seconds(registry, name, reference_at_walls="project")
        assert m["max_speed_ratio"] < 0.01
        assert m["fluid_in_walls"] == 0


def test_still_pool_under_delta_plus_scaled_by_the_flow_speed(registry):
    """What sets the pool in motion under delta_plus is the shift's amplitude, not where it
    acts: with Ma taken from the current max speed (velocity = max) in place of the case's
    sqrt(g H), the same shift law keeps the pool still (0.48 % of sqrt(g H) at 2 s, measured;
    3.5 % with the default); docs/equations.md §9.5."""
    m = _pool_after_two_seconds(registry, "delta_plus", velocity="max")
    assert m["fluid_in_walls"] == 0
    assert m["max_speed_ratio"] < 0.01
    assert m["surface_height_spread"] < 0.05


def test_the_tank_carries_the_weight_of_the_pool(registry):
    """The fluid's force on the walls of a pool at rest: F_y = -rho0 g W H (the weight) to
    2 %, F_x = 0 by symmetry; at t = 0 and after 0.3 s of the solver."""
    case, solver, shifter = build_components(
        registry, RunSpec("hydrostatic_tank", "no_shifting", case_params={"dx": 0.05}))
    sim = Simulation(case, solver, shifter)
    weight = case.rho0 * case.g * case.W * case.H
    for _ in range(2):
        ctx = sim.measure_context()
        row = force_columns(ctx.forces)
        assert abs(row["force_y_tank"] / weight + 1.0) < 0.02
        assert abs(row["force_x_tank"]) < 1e-6 * weight
        assert ctx.force("tank")[1] == row["force_y_tank"]
        sim.advance_to(0.3)


def test_a_moving_body_follows_its_prescribed_motion(registry):
    """The square of moving_square is where wall_motion puts it at every step, the tank
    stays put, and accelerating the square through fluid at rest costs a positive drag
    with no lift (the set-up is symmetric about the square's centre line)."""
    case, solver, shifter = build_components(
        registry, RunSpec("moving_square", "no_shifting", case_params={"D_over_dx": 4.0}))
    sim = Simulation(case, solver, shifter)
    w = sim.state.walls
    square = w.body == w.bodies.index("square")
    sim.advance_to(0.5)
    dx_square = case.wall_motion("square", sim.t)[0]
    assert dx_square > 0.01
    assert np.allclose(w.pos[:, square], w.pos0[:, square] + [[dx_square], [0.0]], atol=1e-12)
    assert np.array_equal(w.pos[:, ~square], w.pos0[:, ~square])
    row = force_columns(sim.measure_context().forces)
    q = 0.5 * case.rho0 * case.U ** 2 * case.D
    assert -row["force_x_square"] / q > 0.5
    assert abs(row["force_y_square"]) < 1e-6 * abs(row["force_x_square"])


def test_no_shift_towards_a_wall_from_within_dx():
    """wcsph's wall guard: next to the floor, a shift into the wall loses its normal part and
    keeps the tangential one; a shift away from the wall and a particle h/2 or more from every
    wall particle are left alone (docs/equations.md §9.5)."""
    from shiftbench.sph.wall_guard import limit_wall_approach
    state = walled_lattice(n_side=10)
    x, y = state.data[0], state.data[1]
    mid = np.abs(x - 5.5 * DX) < 1e-9
    low = np.flatnonzero(mid & (np.abs(y - 0.5 * DX) < 1e-9))[0]
    high = np.flatnonzero(mid & (np.abs(y - 1.5 * DX) < 1e-9))[0]
    away = np.flatnonzero(mid & (np.abs(y - 2.5 * DX) < 1e-9))[0]
    state.data[1, low] -= 0.3 * DX  # 0.7 dx above the first wall row: within h/2 = 0.75 dx
    state.data[1, away] -= 0.3 * DX
    nl = NeighborList(2 * H, 0.0).update(state.pos, state.walls)
    dr = np.zeros((2, state.n))
    dr[:, low] = [0.03 * DX, -0.04 * DX]   # into the floor and along it
    dr[:, high] = [0.0, -0.04 * DX]        # 1 dx from the floor row, beyond h/2: free
    dr[:, away] = [0.0, 0.04 * DX]         # away from the wall: free
    before = dr.copy()
    changed = limit_wall_approach(state, nl, dr, H)
    assert changed == 1
    assert dr[0, low] == pytest.approx(0.03 * DX, rel=1e-9)   # the floor's normal is y here
    assert abs(dr[1, low]) < 1e-12 * DX
    assert np.array_equal(np.delete(dr, low, axis=1), np.delete(before, low, axis=1))


@pytest.mark.slow
@pytest.mark.parametrize("name", [*SHIFTERS, "lniips[free_surface=reference]"])
def test_dam_break_keeps_the_fluid_out_of_the_walls(registry, name):
    """Dam break, H/dx = 20, through t sqrt(g/H) = 7 (collapse, impact, run-up, plunging
    jet): no fluid particle past a wall face at any sample and none out of the tank. Before
    the wall return (docs/equations.md §9.6) and the closed 6 H tank, every method put 1-6
    particles past a face here and single particles of the run-up left over the 3 H far wall
    (measured); the count of particles the solver put back is reported, not asserted."""
    from shiftbench.spec import parse_variant
    method, params = parse_variant(name)
    case, solver, shifter = build_components(
        registry, RunSpec("dam_break", method, case_params={"H_over_dx": 20.0},
                          shifter_params=params))
    sim = Simulation(case, solver, shifter)
    closest = np.inf
    for k in range(1, int(round(case.t_end / 0.05)) + 1):
        sim.advance_to(min(0.05 * k, case.t_end))
        m = case.measure(sim.state, sim.t, sim.measure_context())
        x, y = sim.state.data[0], sim.state.data[1]
        closest = min(closest, y.min(), x.min(), case.L_fluid - x.max())
    assert m["fluid_in_walls_max"] == 0 and m["spilled"] == 0, m
    assert closest >= 0.0, f"{name}: a particle {-closest / case.dx:.2f} dx inside a wall"


def test_a_particle_inside_a_wall_cell_is_mirrored_out():
    """A floor of 3 rows under fluid: a particle 0.2 dx below the face comes back 0.2 dx above
    it with its downward velocity removed and its tangential one kept; one at the top corner
    of a side wall leaves through the nearer side; one already in the fluid is untouched."""
    from shiftbench.api import WallParticles
    from shiftbench.geometry import tank_walls
    from shiftbench.neighbors import NeighborList
    from shiftbench.sph.wall_return import MINUS_Y, PLUS_Y, exposed_faces, return_from_walls
    dx = 0.1
    wall = tank_walls(1.0, 0.5, dx, 3)
    walls = WallParticles(wall, np.zeros(wall.shape[1]), ("tank",),
                          np.full(wall.shape[1], 1000.0 * dx * dx), 1000.0)
    faces = exposed_faces(walls)
    floor_top = np.flatnonzero(np.isclose(wall[1], -0.5 * dx) & (wall[0] > 0) & (wall[0] < 1.0))
    assert np.all(faces[floor_top] & PLUS_Y) and not np.any(faces[floor_top] & MINUS_Y)
    data = np.zeros((5, 3))
    data[:, 0] = [0.43, -0.2 * dx, 0.7, -1.5, 1000.0]     # in the floor
    data[:, 1] = [1.0 + 0.1 * dx, 0.5 - 0.3 * dx, 0.0, 0.0, 1000.0]  # top of the right wall
    data[:, 2] = [0.5, 0.25, 0.3, -0.2, 1000.0]            # in the fluid
    before = data.copy()
    nl = NeighborList(3 * dx, 0.0).update(data[0:2], walls)
    assert return_from_walls(data, nl, walls, faces) == 2
    assert data[1, 0] == pytest.approx(0.2 * dx) and data[3, 0] == 0.0 and data[2, 0] == 0.7
    assert data[0, 1] == pytest.approx(1.0 - 0.1 * dx) and data[1, 1] == pytest.approx(0.5 - 0.3 * dx)
    assert np.array_equal(data[:, 2], before[:, 2])


def test_the_pair_trace_follows_two_particles(tmp_path):
    """cases/dam_break/trace_pair.py (the tracing of the dam break's README): one line per
    logged step, the distance it writes is the one of the positions it writes, the run ends
    as the runner's would (H/dx = 20 completes)."""
    import json
    import math
    from shiftbench_cases.dam_break import trace_pair
    out = tmp_path / "pair.jsonl"
    assert trace_pair.main(["--H-over-dx", "20", "--shifter", "delta_plus", "--pair", "0", "1",
                            "--output", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert rows and [r["step"] for r in rows] == sorted({r["step"] for r in rows})
    dx = 0.6 / 20
    for r in rows:
        assert r["r_dx"] == pytest.approx(math.dist(r["a"][:2], r["b"][:2]) / dx, rel=1e-12)
