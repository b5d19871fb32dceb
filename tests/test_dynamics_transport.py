"""The rigid aggregate (eq. A1-A4 of dynamics/aggregate.py), its contacts and the analytic
ray casts of dynamics/geometry.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmarl_lab.dynamics import aggregate as A
from jaxmarl_lab.dynamics import geometry as G

BODY = A.Body(object_radius=jnp.float32(0.3), robot_radius=jnp.float32(0.085),
              axle=jnp.float32(0.14), friction=jnp.float32(1.0),
              spin_friction=jnp.float32(0.15))
RHO = 0.385


def ring(n, theta=0.0):
    ang = theta + 2 * np.pi * np.arange(n) / n
    return jnp.asarray(np.cos(ang), jnp.float32), jnp.asarray(np.sin(ang), jnp.float32)


def fit(ux, uy, ex, ey, w=None):
    w = jnp.ones_like(ex) if w is None else jnp.asarray(w, jnp.float32)
    return [float(v) for v in A.rigid_fit(jnp.asarray(ux, jnp.float32),
                                          jnp.asarray(uy, jnp.float32), ex, ey, w, BODY)]


# -- eq. A4 ------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 4, 7, 10])
def test_equal_pushes_translate_without_rotation(n):
    ex, ey = ring(n, 0.3)
    vx, vy, om = fit(np.full(n, 0.06), np.full(n, -0.02), ex, ey)
    assert vx == pytest.approx(n * 0.06 / (n + 1.0), rel=1e-5)
    assert vy == pytest.approx(n * -0.02 / (n + 1.0), rel=1e-5)
    assert abs(om) < 1e-6


def test_opposite_pushes_do_not_translate():
    ex, ey = ring(4, 0.1)
    # radial: everyone pulls outwards -> nothing moves
    vx, vy, om = fit(0.1 * ex, 0.1 * ey, ex, ey)
    assert max(abs(vx), abs(vy), abs(om)) < 1e-6
    # two robots face to face pushing against each other
    e2x, e2y = ring(2)
    vx, vy, om = fit([-0.1, 0.1], [0.0, 0.0], e2x, e2y)
    assert max(abs(vx), abs(vy), abs(om)) < 1e-6
    # tangential: pure rotation, Omega = n rho s / (n rho^2 + mu_r)
    vx, vy, om = fit(-0.1 * ey, 0.1 * ex, ex, ey)
    assert max(abs(vx), abs(vy)) < 1e-6
    assert om == pytest.approx(4 * RHO * 0.1 / (4 * RHO ** 2 + 0.15), rel=1e-5)


def test_closed_form_is_the_regularised_least_squares_solution():
    rng = np.random.default_rng(0)
    for n in (2, 5, 10):
        ex, ey = ring(n, rng.uniform(0, 6))
        w = (rng.uniform(size=n) > 0.3).astype(np.float32)
        ux, uy = rng.normal(0, 0.1, (2, n))
        got = fit(ux, uy, ex, ey, w)
        rows, rhs = [], []
        for i in range(n):  # |V + Omega r_i^perp - u_i|^2 weighted by w_i
            rpx, rpy = -RHO * float(ey[i]), RHO * float(ex[i])
            rows += [np.sqrt(w[i]) * np.array([1, 0, rpx]), np.sqrt(w[i]) * np.array([0, 1, rpy])]
            rhs += [np.sqrt(w[i]) * ux[i], np.sqrt(w[i]) * uy[i]]
        rows += [np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, np.sqrt(0.15)])]
        rhs += [0.0, 0.0, 0.0]
        want = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
        np.testing.assert_allclose(got, want, atol=1e-6)


def test_a_failed_robot_changes_nothing():
    ex, ey = ring(5, 0.7)
    rng = np.random.default_rng(1)
    ux, uy = rng.normal(0, 0.1, (2, 5))
    w = np.array([1, 1, 0, 1, 1], np.float32)
    base = fit(ux, uy, ex, ey, w)
    ux2, uy2 = ux.copy(), uy.copy()
    ux2[2], uy2[2] = 50.0, -80.0  # whatever the failed robot's wheels say
    assert fit(ux2, uy2, ex, ey, w) == pytest.approx(base, abs=1e-7)
    keep = np.array([0, 1, 3, 4])  # the same as a ring without it
    assert fit(ux[keep], uy[keep], ex[keep], ey[keep]) == pytest.approx(base, abs=1e-7)
    assert fit(ux, uy, ex, ey, np.zeros(5)) == [0.0, 0.0, 0.0]  # nobody attached: rest


# -- contacts ----------------------------------------------------------------------------


def world(cyl=(), gate=None, width=10.0, height=6.0):
    k = max(len(cyl), 1)
    xs = [c[0] for c in cyl] + [0.0] * (k - len(cyl))
    ys = [c[1] for c in cyl] + [0.0] * (k - len(cyl))
    lo, hi = (-1.0, height + 1) if gate is None else (gate[1], gate[2])
    return A.World(width=jnp.float32(width), height=jnp.float32(height),
                   cyl_x=jnp.asarray(xs, jnp.float32), cyl_y=jnp.asarray(ys, jnp.float32),
                   cyl_on=jnp.arange(k) < len(cyl), cyl_r=jnp.float32(0.3),
                   gate_x=jnp.float32(5.0 if gate is None else gate[0]),
                   gate_lo=jnp.float32(lo), gate_hi=jnp.float32(hi))


def push(w_, start, velocity, steps=300, n=4, theta=0.0, spin=0.0):
    """Drive the aggregate with a constant velocity through resolve_contacts; its path."""
    ax, ay = ring(n)
    wts = jnp.ones(n)

    def step(pose, _):
        cx, cy, th = pose
        cx, cy, th, ex, ey, _ = A.resolve_contacts(
            cx, cy, th, cx + velocity[0], cy + velocity[1], th + spin, ax, ay, wts, BODY, w_)
        depth = A.penetration(cx, cy, ex, ey, wts, BODY, w_)[0]
        return (cx, cy, th), jnp.stack([cx, cy, th, depth])

    pose = (jnp.float32(start[0]), jnp.float32(start[1]), jnp.float32(theta))
    return np.asarray(jax.lax.scan(step, pose, None, length=steps)[1])


def test_the_aggregate_slides_along_a_wall_and_never_enters_it():
    path = push(world(), (8.0, 3.0), (0.01, 0.004))  # into the right wall, and up
    assert path[:, 3].max() <= A.CONTACT_TOL
    assert path[-1, 0] == pytest.approx(10.0 - RHO - 0.085, abs=2e-3)  # a robot touches it
    assert path[-1, 1] > 3.5  # the tangential part of the motion went on


def test_cylinders_and_the_gate_block_the_aggregate():
    path = push(world(cyl=[(6.0, 3.0)]), (4.0, 3.0), (0.01, 0.0), spin=0.01)
    assert path[:, 3].max() <= A.CONTACT_TOL
    gap = np.hypot(path[:, 0] - 6.0, path[:, 1] - 3.0)  # object centre to cylinder centre
    assert gap.min() >= 0.6 - A.CONTACT_TOL and path[-1, 0] < 4.0 + 300 * 0.01 - 0.5
    gate = world(gate=(5.0, 1.0, 2.5))
    path = push(gate, (3.0, 4.5), (0.01, 0.0))  # the wall part of the gate
    assert path[:, 3].max() <= A.CONTACT_TOL and path[:, 0].max() < 5.0
    path = push(gate, (3.0, 1.75), (0.01, 0.0), n=2, theta=0.0)  # through the 1.5 m opening
    assert path[:, 3].max() <= A.CONTACT_TOL and path[-1, 0] > 5.5


def test_a_failed_robot_does_not_touch_the_walls():
    # robot 0 (at +x) pokes its 0.085 m into the right wall; the object and the others do not
    ex, ey = ring(4)
    cx, cy = jnp.float32(10.0 - RHO), jnp.float32(3.0)
    depth, nx, ny, _ = A.penetration(cx, cy, ex, ey, jnp.ones(4), BODY, world())
    assert float(depth) == pytest.approx(0.085, abs=1e-5) and (float(nx), float(ny)) == (-1, 0)
    failed = jnp.array([0.0, 1.0, 1.0, 1.0])  # detached, it blocks nothing
    assert float(A.penetration(cx, cy, ex, ey, failed, BODY, world())[0]) < 0
    out = A.resolve_contacts(cx, cy, 0.0, cx, cy, 0.0, ex, ey, failed, BODY, world())
    assert (float(out[0]), bool(out[5])) == (pytest.approx(10.0 - RHO), False)


# -- ray casts ---------------------------------------------------------------------------


def test_two_deepest_contacts_are_the_first_two_maxima_in_candidate_order():
    """Hand cases, then random ones with ties and absent (-inf) contacts against a loop:
    the deepest candidate (the earlier on a tie) and the deepest of the others."""
    walls = [(jnp.float32(d), float(k), -float(k)) for k, d in enumerate((0.1, 0.4, 0.4, -1.0))]
    (d1, x1, y1), (d2, x2, y2) = A._two_deepest(walls)
    assert (float(d1), float(x1), float(y1), float(d2), float(x2), float(y2)) == pytest.approx(
        (0.4, 1.0, -1.0, 0.4, 2.0, -2.0))
    rng = np.random.default_rng(0)
    for _ in range(50):
        k, n = rng.integers(2, 9), 6
        depth = rng.choice([-np.inf, -0.5, 0.0, 0.25, 0.5], size=(k, n)).astype(np.float32)
        nx, ny = rng.normal(size=(k, n)).astype(np.float32), rng.normal(size=k)
        got = A._two_deepest([(jnp.asarray(depth[j]), jnp.asarray(nx[j]), float(ny[j]))
                              for j in range(k)])
        for i in range(n):
            first = int(np.argmax(depth[:, i]))  # numpy's argmax: the first maximum
            rest = np.where(np.arange(k) == first, -np.inf, depth[:, i])
            second = int(np.argmax(rest))
            assert [float(v[i]) for v in got[0]] == [depth[first, i], nx[first, i],
                                                     np.float32(ny[first])]
            assert float(got[1][0][i]) == rest[second]
            if np.isfinite(rest[second]):  # no second contact: its normal is never read
                assert [float(v[i]) for v in got[1][1:]] == [nx[second, i],
                                                             np.float32(ny[second])]
    with jax.enable_x64(True):  # float64 candidates keep their precision: 1e-12 apart
        (d1, x1, _), (d2, x2, _) = A._two_deepest([(jnp.asarray(0.1), 1.0, 0.0),
                                                   (jnp.asarray(0.1 + 1e-12), 2.0, 0.0)])
        assert d1.dtype == jnp.float64 and (float(x1), float(x2)) == (2.0, 1.0)


def test_ray_circle_matches_the_analytic_distance():
    rng = np.random.default_rng(2)
    o = rng.uniform(-1, 1, (500, 2))
    a = rng.uniform(0, 2 * np.pi, 500)
    c = rng.uniform(-3, 3, (500, 2))
    r = rng.uniform(0.1, 1, 500)
    got = np.asarray(G.ray_circle(*o.T, np.cos(a), np.sin(a), *c.T, r))
    d = np.stack([np.cos(a), np.sin(a)], -1)
    for i in range(500):  # the smaller root of |o + t d - c| = r, by numpy
        roots = np.roots([1.0, 2 * d[i] @ (o[i] - c[i]), (o[i] - c[i]) @ (o[i] - c[i]) - r[i] ** 2])
        roots = np.real(roots[np.isreal(roots)])
        inside = np.linalg.norm(o[i] - c[i]) <= r[i]
        want = 0.0 if inside else (roots[roots >= 0].min() if (roots >= 0).any() else np.inf)
        assert got[i] == pytest.approx(want, rel=1e-4, abs=1e-5)
    assert float(G.ray_circle(0.0, 0.0, 1.0, 0.0, 5.0, 0.5, 1.0)) == pytest.approx(
        5 - np.sqrt(0.75), rel=1e-6)
    assert float(G.ray_circle(0.0, 0.0, -1.0, 0.0, 5.0, 0.0, 1.0)) == np.inf  # behind


def test_ray_segment_and_the_gate_match_the_analytic_distance():
    for a in np.linspace(-1.2, 1.2, 41):
        dx, dy = np.cos(a), np.sin(a)
        t = float(G.ray_segment(0.0, 0.0, dx, dy, 3.0, -1.0, 3.0, 1.0))
        want = 3 / np.cos(a) if abs(3 * np.tan(a)) <= 1 else np.inf
        assert t == pytest.approx(want, rel=1e-5)
        # the gate = two segments; with an opening (0.5, 2)
        gate = float(G.ray_wall_with_gap(0.0, 1.0, dx, dy, 3.0, 0.0, 6.0, 0.5, 2.0))
        two = min(float(G.ray_segment(0.0, 1.0, dx, dy, 3.0, 0.0, 3.0, 0.5)),
                  float(G.ray_segment(0.0, 1.0, dx, dy, 3.0, 2.0, 3.0, 6.0)))
        assert gate == pytest.approx(two, rel=1e-5)
    assert float(G.ray_segment(0.0, 0.0, 1.0, 0.0, 3.0, 0.0, 3.0, 0.0)) == np.inf  # a point
    assert float(G.ray_segment(0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 5.0, 1.0)) == np.inf  # parallel
    # from inside the arena: the nearer wall
    assert float(G.ray_box_inside(2.0, 1.0, 0.0, -1.0, 0, 0, 10, 6)) == pytest.approx(1.0)
    s = np.sqrt(0.5)
    assert float(G.ray_box_inside(9.0, 1.0, s, s, 0, 0, 10, 6)) == pytest.approx(np.sqrt(2))


def test_proximity_is_1_at_contact_and_0_beyond_range():
    assert float(G.proximity(0.085, 0.085, 2.0)) == 1.0
    assert float(G.proximity(1.085, 0.085, 2.0)) == pytest.approx(0.5)
    assert float(G.proximity(2.2, 0.085, 2.0)) == 0.0
    assert float(G.proximity(jnp.inf, 0.085, 2.0)) == 0.0


def test_polynomial_trigonometry_is_accurate():
    x = jnp.linspace(-np.pi, np.pi, 100001, dtype=jnp.float32)
    c, s = G.cos_sin(x)
    assert float(jnp.abs(c - jnp.cos(x)).max()) < 2e-6
    assert float(jnp.abs(s - jnp.sin(x)).max()) < 2e-6
    y, xx = np.random.default_rng(3).normal(size=(2, 100000)).astype(np.float32)
    assert np.abs(np.asarray(G.atan2(y, xx)) - np.arctan2(y, xx)).max() < 1e-5
    assert float(G.atan2(0.0, 0.0)) == 0.0 and float(G.atan2(0.0, -1.0)) == pytest.approx(np.pi)


def all_pairs_readings(cx, cy, ex, ey, hx, hy, w, k_rays, rng_):
    """Readings of every robot against every other attached robot (no culling), with the
    object occluding: the reference the ring-neighbour culling must equal."""
    px, py = cx + RHO * ex, cy + RHO * ey
    dx, dy = A.ray_directions(hx, hy, k_rays)
    ox, oy = px[:, None, None], py[:, None, None]
    t = G.ray_circle(ox, oy, dx[:, :, None], dy[:, :, None], px[None, None, :],
                     py[None, None, :], 0.085)
    n = ex.shape[0]
    other = (w[None, None, :] > 0) & ~np.eye(n, dtype=bool)[:, None, :]
    near = jnp.where(other, t, jnp.inf).min(-1)
    behind = G.ray_circle(px[:, None], py[:, None], dx, dy, cx, cy, 0.3)
    p = jnp.where(near < behind, G.proximity(near, 0.085, rng_), 0.0)
    return jnp.where((w > 0)[:, None], p, 0.0)


@jax.jit
def culled(ex, ey, hx, hy, w, n):
    big = world(width=40.0, height=40.0)  # walls out of range
    return A.proximity_readings(jnp.float32(20), jnp.float32(20), ex, ey, hx, hy, w, n, BODY,
                                big, 24, jnp.float32(2.0))


@pytest.mark.parametrize("n", range(2, 11))
def test_ring_neighbour_culling_equals_all_pairs(n):
    rng = np.random.default_rng(n)
    for trial in range(3):
        theta = rng.uniform(-np.pi, np.pi)
        ex, ey = ring(n, theta)
        h = rng.uniform(-np.pi, np.pi, n)
        hx, hy = jnp.asarray(np.cos(h), jnp.float32), jnp.asarray(np.sin(h), jnp.float32)
        w = jnp.asarray(rng.uniform(size=n) > 0.2 * trial, jnp.float32)
        for slots in (n, 10):  # the same ring inside a larger static team
            pad = slots - n
            padf = (lambda a: jnp.concatenate([a, jnp.zeros(pad)])) if pad else (lambda a: a)
            got = culled(padf(ex), padf(ey), padf(hx), padf(hy), padf(w), jnp.int32(n))[:n]
            want = jax.jit(all_pairs_readings, static_argnums=(7,))(
                20.0, 20.0, ex, ey, hx, hy, w, 24, 2.0)
            np.testing.assert_allclose(got, want, atol=1e-5)
