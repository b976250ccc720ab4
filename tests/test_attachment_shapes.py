"""Attachment shapes of beams (docs/formulation.md §7.5) against the exact
frequency equations of Euler-Bernoulli beams and bars carrying rigid bodies:

* a clamped-free beam with a tip body of mass ``M`` and rotary inertia ``J`` (the 4x4 boundary
  determinant), in either bending direction;
* a body mid-span, and bodies at two stations (the ``4S x 4S`` determinant of ``S`` segments,
  itself checked against an independent Hermite finite-element model and against the 4x4 one);
* bars with a tip mass (axial) or a tip polar inertia (torsion): ``kL tan kL = m / M``.

Every beam is a part of one forest compiled once; the parameter sets ``(M, J)`` are new masses
and inertias (``replace_body_param``), not new programs. The plain eigenfunction basis
(``attachment_shapes=False``) is in the forest too, to show that it misses the target.

``python tests/test_attachment_shapes.py`` prints the table of errors quoted in
docs/formulation.md (both bases for every part: two compiles)."""

import numpy as np
import pytest
from scipy.optimize import brentq

import flexmb as fm
from flexmb import io, scenes
from flexmb.scene._shapes import bending_shapes

# unit beam for bending: L = EI = rho A = 1 (E = 1e6, I = 1e-6); bending along z has E Iy = 2 so
# that its frequencies differ from those along y (decoupled parts of equal frequency would mix)
L, EI_Y, EI_Z = 1.0, 1.0, 2.0
SECTION = dict(E=1e6, G=1e6, rho=1.0, A=1.0, Iy=2e-6, Iz=1e-6)
# bar for axial and torsion: EA = rho A = 1, GJ = 2, rho Ip = 1
BAR = dict(E=1.0, G=2.0, rho=1.0, A=1.0, Iy=0.5, Iz=0.5)
MID = 0.4                       # station of the mid-span body
SETS = [(0.5, 0.02), (0.5, 1.0), (0.5, 0.0), (2.0, 0.1), (0.1, 0.001)]  # (M, J)
TARGET = 1e-3                   # first three frequencies within 0.1 %


# ---------------------------------------------------------------------------------------------
# exact frequency equations
# ---------------------------------------------------------------------------------------------
def _w_basis(beta, x, d):
    """``d``-th x-derivative of (cosh, sinh, cos, sin)(beta x): ``[..., 4]`` for ``beta [...]``."""
    c, s, co, si = np.cosh(beta * x), np.sinh(beta * x), np.cos(beta * x), np.sin(beta * x)
    return (beta**d)[..., None] * np.stack([[c, s, co, si], [s, c, -si, co], [c, s, -co, -si], [s, c, si, -co]][d], -1)


def tip_body_determinant(beta, M, J, EI=1.0, rhoA=1.0):
    """Clamped-free beam, tip body (mass M, rotary inertia J about the tip), w = c . (cosh, sinh,
    cos, sin)(beta x), w^2 = beta^4 EI / rho A. Rows: w(0) = 0, w'(0) = 0 and the tip's natural
    conditions from the variation of the Lagrangian (beam plus M w(L)^2 / 2 + J w'(L)^2 / 2):
    EI w''(L) = J w^2 w'(L) (the body's inertia moment), EI w'''(L) = -M w^2 w(L)."""
    beta = np.asarray(beta, float)
    w2 = (beta**4 * EI / rhoA)[..., None]
    B = lambda x, d: _w_basis(beta, x, d)  # noqa: E731
    return np.linalg.det(np.stack([B(0, 0), B(0, 1), EI * B(L, 2) - J * w2 * B(L, 1),
                                   EI * B(L, 3) + M * w2 * B(L, 0)], -2))


def stations_determinant(beta, bodies, EI=1.0, rhoA=1.0):
    """Clamped-free beam carrying bodies ``(a, M, J)`` (``0 < a <= L``, increasing): ``S``
    segments cut at the stations (the last of zero length if a body is at the tip), in segment
    ``s`` ``w = c_s . basis(beta (x - x_s))``. Rows: the clamp (2); per station continuity of
    ``w``, ``w'`` and the jumps of the moment and shear that the body's inertia takes,
    ``EI [w''] = -J w^2 w'(a)``, ``EI [w'''] = M w^2 w(a)`` (right minus left; the variation of
    the Lagrangian); the free end (2)."""
    beta = np.asarray(beta, float)
    w2 = (beta**4 * EI / rhoA)[..., None]
    starts = [0.0] + [a for a, _, _ in bodies]
    S = len(starts)
    rows = []
    B = lambda x, d: _w_basis(beta, x, d)  # noqa: E731

    def row(pairs):
        r = np.zeros(beta.shape + (4 * S,))
        for s, v in pairs:
            r[..., 4 * s:4 * s + 4] += v
        return r

    rows += [row([(0, B(0, 0))]), row([(0, B(0, 1))])]
    for i, (a, M, J) in enumerate(bodies, start=1):
        ell = a - starts[i - 1]
        rows += [row([(i - 1, B(ell, 0)), (i, -B(0, 0))]), row([(i - 1, B(ell, 1)), (i, -B(0, 1))]),
                 row([(i, EI * B(0, 2)), (i - 1, -EI * B(ell, 2) + J * w2 * B(ell, 1))]),
                 row([(i, EI * B(0, 3)), (i - 1, -EI * B(ell, 3) - M * w2 * B(ell, 0))])]
    rows += [row([(S - 1, B(L - starts[-1], 2))]), row([(S - 1, B(L - starts[-1], 3))])]
    return np.linalg.det(np.stack(rows, -2))


def _roots(f, n=3, lo=0.05, hi=14.0, step=0.005):
    """First ``n`` sign changes of ``f`` on ``[lo, hi]``, refined by Brent's method."""
    grid = np.arange(lo, hi, step)
    vals = f(grid)
    idx = np.nonzero(vals[:-1] * vals[1:] < 0)[0][:n]
    assert idx.size == n, f"found {idx.size} roots"
    return np.array([brentq(f, grid[i], grid[i + 1], xtol=1e-14, rtol=1e-14) for i in idx])


#: roots of 1 + cos(bL) cosh(bL) = 0 (textbook values)
CLAMPED_FREE_BETA_L = np.array([1.875104069, 4.694091133, 7.854757438, 10.99554073, 14.13716839, 17.27875953])


def _betas(m):
    """``beta_k`` of the first ``m`` clamped-free eigenfunctions."""
    return CLAMPED_FREE_BETA_L[:m] / L


def exact_tip(M, J, EI=1.0):
    """First three natural frequencies (rad/s) of the tip-body cantilever."""
    return _roots(lambda b: tip_body_determinant(b, M, J, EI)) ** 2 * np.sqrt(EI)


def exact_stations(bodies, EI=1.0):
    return _roots(lambda b: stations_determinant(b, bodies, EI)) ** 2 * np.sqrt(EI)


def exact_bar(tip, stiffness=1.0, inertia=1.0):
    """Fixed-free bar (axial: EA, rho A; torsion: GJ, rho Ip) with a tip mass (or polar inertia)
    ``tip``: u = sin kx, stiffness u'(L) = tip w^2 u(L), w^2 = k^2 stiffness / inertia, so
    cos kL - (tip k / inertia) sin kL = 0."""
    k = _roots(lambda k: np.cos(k * L) - tip * k / inertia * np.sin(k * L), hi=12.0)
    return k * np.sqrt(stiffness / inertia)


def fe_frequencies(bodies, n_el=40, EI=1.0, rhoA=1.0, held=(0, 1)):
    """Independent check of the determinants: Hermite-cubic beam elements (consistent mass),
    the bodies' M and J lumped on the deflection and slope of their nodes (``a * n_el`` whole);
    ``held``: the nodal coordinates held (default the clamp at ``x = 0``; negative: from the far
    end); rigid-body (zero) modes left out."""
    h = L / n_el
    k = EI / h**3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                              [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    m = rhoA * h / 420 * np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                   [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    nd = 2 * (n_el + 1)
    K, Mm = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_el):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += k
        Mm[2 * e:2 * e + 4, 2 * e:2 * e + 4] += m
    for a, M, J in bodies:
        node = int(round(a / h))
        assert abs(node * h - a) < 1e-12
        Mm[2 * node, 2 * node] += M
        Mm[2 * node + 1, 2 * node + 1] += J
    keep = np.setdiff1d(np.arange(nd), np.asarray(held, int) % nd)
    lam = np.sort(np.linalg.eigvals(np.linalg.solve(Mm[np.ix_(keep, keep)], K[np.ix_(keep, keep)])).real)
    return np.sqrt(lam[lam > 1e-6][:3])


# ---------------------------------------------------------------------------------------------
# the forest: every part a clamped beam (or bar) carrying rigid bodies
# ---------------------------------------------------------------------------------------------
def _body(name, M=0.5, J=0.02):
    return fm.Body(name, M, inertia=np.eye(3) * J)


def _part(beam, stations):
    bodies = [_body(f"body{i}") for i in range(len(stations))]
    joints = [fm.Fixed("clamp", None, beam.name)] + [
        fm.Fixed(f"weld{i}", beam.name, b.name, position=(a, 0.0, 0.0)) for i, (a, b) in enumerate(zip(stations, bodies))]
    return fm.Scene([beam] + bodies, joints)


def parts(attachment_shapes="auto", plain=True):
    """``{part: (scene, exact(M, J), stations)}``; ``plain``: add the tip beam with the plain
    eigenfunction basis."""
    bend = dict(bending_y=0, bending_z=0, attachment_shapes=attachment_shapes)
    out = {
        "tip_y": (fm.Beam("beam", L, **SECTION, **{**bend, "bending_y": 6}), [L], lambda M, J: exact_tip(M, J, EI_Y)),
        "tip_z": (fm.Beam("beam", L, **SECTION, **{**bend, "bending_z": 6}), [L], lambda M, J: exact_tip(M, J, EI_Z)),
        "mid": (fm.Beam("beam", L, **SECTION, **{**bend, "bending_y": 6}), [MID],
                lambda M, J: exact_stations([(MID, M, J)])),
        "two": (fm.Beam("beam", L, **SECTION, **{**bend, "bending_y": 7}), [0.5, L],
                lambda M, J: exact_stations([(0.5, M, J), (L, M, J)])),
        "axial": (fm.Beam("beam", L, **BAR, **{**bend, "axial": 5}, strain="linear"), [L],
                  lambda M, J: exact_bar(M, stiffness=1.0, inertia=1.0)),
        "torsion": (fm.Beam("beam", L, **BAR, **{**bend, "torsion": 5}), [L],
                    lambda M, J: exact_bar(J, stiffness=2.0, inertia=1.0)),
    }
    if plain:
        out["plain"] = (fm.Beam("beam", L, **SECTION, bending_y=6, attachment_shapes=False), [L],
                        lambda M, J: exact_tip(M, J, EI_Y))
    return {k: (_part(b, st), exact, st) for k, (b, st, exact) in out.items()}


def compile_forest(p):
    return fm.compile_scene(scenes.forest({k: sc for k, (sc, _, _) in p.items()}))


def with_bodies(model, p, M, J):
    """Every attached body's mass ``M`` and inertia ``J U`` (no recompile)."""
    for key, (sc, _, _) in p.items():
        for b in sc.bodies[1:]:
            model = fm.replace_body_param(model, "mass", f"{key}/{b.name}", M)
            model = fm.replace_body_param(model, "inertia", f"{key}/{b.name}", np.eye(3) * J)
    return model


def part_frequencies(model, p):
    """``{part: its first three natural frequencies}`` from ``flexmb.modes`` (each mode assigned to
    the beam whose modal coordinates carry its largest entry; the parts do not couple)."""
    md = fm.modes(model, model.state())
    found = {k: [] for k in p}
    for k in range(len(md)):
        body = md.names[int(np.argmax(np.abs(md.vector(k))))][0]
        found[body.split("/")[0]].append(md.omega[k])
    return {k: np.array(v[:3]) for k, v in found.items()}


def errors(model, p, M, J):
    got = part_frequencies(with_bodies(model, p, M, J), p)
    return {k: got[k] / exact(M, J) - 1 for k, (_, exact, _) in p.items()}


@pytest.fixture(scope="module")
def forest():
    p = parts()
    return compile_forest(p), p


# ---------------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------------
def test_exact_equations_agree_with_each_other_and_finite_elements():
    """The 4x4 tip determinant, the segment determinant with a body at the tip, and the
    independent finite-element model agree (the derivations check each other)."""
    for M, J in SETS:
        tip = exact_tip(M, J)
        np.testing.assert_allclose(exact_stations([(L, M, J)]), tip, rtol=1e-10)
        np.testing.assert_allclose(fe_frequencies([(L, M, J)]), tip, rtol=1e-6)
        np.testing.assert_allclose(fe_frequencies([(MID, M, J)]), exact_stations([(MID, M, J)]), rtol=1e-6)
        two = [(0.5, M, J), (L, M, J)]
        np.testing.assert_allclose(fe_frequencies(two), exact_stations(two), rtol=1e-6)
    # the classic limit: no body, beta L = 1.8751, 4.6941, 7.8548
    np.testing.assert_allclose(exact_tip(0.0, 0.0) ** 0.5, CLAMPED_FREE_BETA_L[:3], rtol=1e-9)


@pytest.mark.parametrize("M, J", SETS)
def test_first_three_frequencies_within_a_tenth_of_a_percent(forest, M, J):
    """Tip body (both bending directions), mid-span body, bodies at two stations, axial and
    torsion bars: the first three frequencies of ``flexmb.modes`` within 0.1 % of the exact
    equations, with 6 shapes per bending direction (7 for two stations) and 5 axial or torsion
    shapes, by ``attachment_shapes="auto"`` (the default)."""
    model, p = forest
    err = errors(model, p, M, J)
    for part, e in err.items():
        if part != "plain":
            assert np.all(np.abs(e) < TARGET), (part, M, J, e)


def test_the_plain_eigenfunction_basis_misses_the_target(forest):
    """The same tip-body beam with the eigenfunctions only (``attachment_shapes=False``): the
    second frequency 5 % off with rotary inertia 0.02 m L^2 (the attachment basis: 1e-7)."""
    model, p = forest
    err = errors(model, p, 0.5, 0.02)
    assert abs(err["plain"][1]) > 3e-2, err["plain"]
    assert np.all(np.abs(err["tip_y"]) < 1e-5), err["tip_y"]
    assert np.all(np.abs(err["plain"]) >= np.abs(err["tip_y"]))


def test_attachment_shapes_are_orthogonal_and_normalised(forest):
    """The attachment shapes are mass-orthogonal to the eigenfunctions and to each other and
    normalised like them (modal mass ``rho A L U``); for the uniform beam they are
    stiffness-orthogonal to the eigenfunctions too (``integral phi_k'' s'' = beta_k^4 integral
    phi_k s`` by parts: the boundary terms vanish); the eigenfunctions have no curvature at the
    free end, the tip's moment shape has."""
    model, _ = forest
    for key, n_att in (("tip_y", 2), ("mid", 2), ("two", 4)):
        fd = model.topo.flex.data[f"{key}/beam"]
        np.testing.assert_allclose(fd.mass_matrix(), np.eye(fd.n_modes) * L, rtol=0, atol=1e-10)  # rho A L = 1
        m = fd.n_modes - n_att
        K = fd.stiffness
        betas = _betas(m)
        np.testing.assert_allclose(np.diag(K)[:m], betas**4 * L, rtol=1e-8)
        assert np.abs(K[:m, m:]).max() < 1e-9 * np.abs(K).max()
    ddv = model.topo.flex.data["tip_y/beam"].strain_shapes(L)["ddv"]
    assert np.abs(ddv[:4]).max() < 1e-9 and np.abs(ddv[4:]).max() > 1.0


def ritz_frequencies(beam, bodies, rigid):
    """The Rayleigh-Ritz frequencies of a beam's discretisation (``FlexData``: modal mass and
    stiffness, ``shape_at``) carrying rigid bodies ``(a, M, J)`` in its ``x-y`` plane, with the
    rigid motions ``rigid`` (powers of ``x``) that its joint would supply added to the basis:
    the reduction flexmb's model makes of such a scene at rest, in NumPy."""
    fd = beam.discretize(attachments=[(a, 0.0, 0.0) for a, _, _ in bodies])
    xq, wq = np.polynomial.legendre.leggauss(60)
    xq, wq = (xq + 1) * L / 2, wq * L / 2
    def values(x):  # v and its slope for the rigid motions, then the modes
        Phi, Psi = fd.shape_at([x, 0.0, 0.0])
        return (np.concatenate([[x**p for p in rigid], Phi[1]]),
                np.concatenate([[p * x ** (p - 1) if p else 0.0 for p in rigid], Psi[2]]))
    V = np.stack([values(x)[0] for x in xq])
    Mm = V.T @ (wq[:, None] * V)  # rho A = 1: the modal block is fd.mass_matrix()
    K = np.zeros_like(Mm)
    K[len(rigid):, len(rigid):] = fd.stiffness
    for a, M, J in bodies:
        v, th = values(a)
        Mm += M * np.outer(v, v) + J * np.outer(th, th)
    lam = np.sort(np.linalg.eigvals(np.linalg.solve(Mm, K)).real)
    return np.sqrt(lam[lam > 1e-6][:3])


@pytest.mark.parametrize("boundary, rigid, held", [("pinned-free", (1,), (0,)),
                                                   ("clamped-clamped", (), (0, 1, -2, -1)),
                                                   ("free-free", (0, 1), ())])
def test_other_boundaries_converge_too(boundary, rigid, held):
    """Pinned and free joint ends (their static shapes balance the load by the rigid
    accelerations: inertia relief) and a clamped far end: a body at the tip (not for
    clamped-clamped) and one at 0.4 L; the first three frequencies of the reduction within 0.1 %
    of a 40-element finite-element model with 6 shapes, where the eigenfunctions alone are
    percents off."""
    for bodies in ([(L, 0.5, 0.02)], [(MID, 0.5, 0.2)]):
        if boundary == "clamped-clamped" and bodies[0][0] == L:
            continue
        exact = fe_frequencies(bodies, held=held)
        beam = lambda att: fm.Beam("beam", L, **SECTION, bending_y=6, boundary=boundary,  # noqa: E731
                                   attachment_shapes=att)
        with_att = ritz_frequencies(beam("auto"), bodies, rigid) / exact - 1
        plain = ritz_frequencies(beam(False), bodies, rigid) / exact - 1
        assert np.all(np.abs(with_att) < TARGET), (bodies, with_att)
        assert np.abs(plain).max() > 1e-2, (bodies, plain)


def test_nothing_changes_without_a_child_or_with_few_shapes():
    """A beam that carries nothing keeps the eigenfunctions (the same arrays as
    ``attachment_shapes=False``, equal to the clamped-free eigenfunctions at the mass points);
    so does a beam whose family would keep fewer than three eigenfunctions (``"auto"``), and an
    axial family whose stretch shape already is the tip force's static shape."""
    def flex(beam, stations):
        return fm.compile_scene(_part(beam, stations)).topo.flex.data["beam"]

    def same(a, b):
        for f in ("r", "m", "Phi", "stiffness", "strain_axial", "strain_slope"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        np.testing.assert_array_equal(a.shape_at([0.7, 0, 0])[1], b.shape_at([0.7, 0, 0])[1])

    beam = fm.Beam("beam", L, **SECTION, bending_y=6, bending_z=3, axial=2, torsion=2)
    alone = fm.compile_scene(fm.Scene([beam], [fm.Fixed("clamp", None, "beam")])).topo.flex.data["beam"]
    same(alone, beam.discretize())
    same(alone, flex(fm.Beam("beam", L, **SECTION, bending_y=6, bending_z=3, axial=2, torsion=2,
                             attachment_shapes=False), [L]))
    xq = alone.r[: alone.r.shape[0] // 4, 0]  # the stations of the first quarter of mass points
    np.testing.assert_array_equal(alone.Phi[: xq.size, 1, 2:8], bending_shapes("clamped-free", 6, L, xq))
    few = dict(SECTION, bending_y=4)  # 4 < 2 + 3: the eigenfunctions stay
    same(flex(fm.Beam("beam", L, **few), [L]), flex(fm.Beam("beam", L, **few, attachment_shapes=False), [L]))
    stretch = dict(SECTION, bending_y=0, axial=4)  # nonlinear strain: x / L is the tip force's shape
    same(flex(fm.Beam("beam", L, **stretch), [L]), flex(fm.Beam("beam", L, **stretch, attachment_shapes=False), [L]))
    assert not np.array_equal(flex(fm.Beam("beam", L, **stretch), [0.5]).Phi,
                              flex(fm.Beam("beam", L, **stretch, attachment_shapes=False), [0.5]).Phi)


def test_counts_names_and_explicit_stations(forest):
    """``bending_y = n`` is the total: the names stay ``bend_y1 ... bend_yn``. Explicit stations
    give the same shapes as the scene's; ``True`` uses them down to one eigenfunction."""
    model, _ = forest
    fd = model.topo.flex.data["mid/beam"]
    assert fd.mode_names == tuple(f"bend_y{k}" for k in range(1, 7))
    explicit = fm.Beam("beam", L, **SECTION, bending_y=6, bending_z=0, attachment_shapes=[MID]).discretize()
    for f in ("r", "m", "Phi", "stiffness"):
        np.testing.assert_allclose(getattr(explicit, f), getattr(fd, f), rtol=0, atol=1e-14, err_msg=f)
    assert fm.Beam("beam", L, **SECTION, bending_y=6, attachment_shapes=(L,)).discretize().mode_names == \
        tuple(f"bend_y{k}" for k in range(1, 7))
    # two stations, 6 shapes: "auto" keeps the eigenfunctions (6 < 4 + 3), True takes 2 + 4
    two = [0.5, L]
    auto = fm.compile_scene(_part(fm.Beam("beam", L, **SECTION, bending_y=6), two)).topo.flex.data["beam"]
    forced = fm.compile_scene(_part(fm.Beam("beam", L, **SECTION, bending_y=6, attachment_shapes=True),
                                    two)).topo.flex.data["beam"]
    betas = _betas(6)
    np.testing.assert_allclose(np.diag(auto.stiffness), betas**4 * L, rtol=1e-8)
    np.testing.assert_allclose(np.diag(forced.stiffness)[:2], betas[:2] ** 4 * L, rtol=1e-8)
    assert not np.allclose(np.diag(forced.stiffness)[2:], betas[2:] ** 4 * L, rtol=1e-3)


def test_bad_attachment_shapes_name_the_body_and_field():
    for value, match in (("yes", "must be 'auto', True, False or a sequence"),
                         ([0.5, 1.5], r"station x = 1.5 is off the beam \[0, 1.0\]"),
                         ([[0.5]], "flat sequence"), ([np.nan], "NaN or inf")):
        with pytest.raises(fm.SceneError, match=f"body 'b': field 'attachment_shapes'.*({match})"):
            fm.Beam("b", L, attachment_shapes=value).validated()
    with pytest.raises(fm.SceneError, match="body 'rope': field 'attachment_shapes': a tether has no attachment"):
        fm.Tether("rope", L, attachment_shapes=True).validated()


def test_scene_files_keep_the_field():
    for value in ("auto", True, False, (0.25, 0.5)):
        scene = _part(fm.Beam("beam", L, **SECTION, bending_y=5, attachment_shapes=value), [L])
        back = io.loads_scene(io.dumps_scene(scene)).scene
        assert back.bodies[0].validated().attachment_shapes == scene.bodies[0].validated().attachment_shapes


# ---------------------------------------------------------------------------------------------
# the table of docs/formulation.md
# ---------------------------------------------------------------------------------------------
def _table():
    """Errors (%) of the first three frequencies, eigenfunctions only vs attachment shapes: the
    largest over the parameter sets :data:`SETS` of each part (``flexmb.modes``), then the tip
    body by the number of shapes (the NumPy reduction :func:`ritz_frequencies`)."""
    import jax
    jax.config.update("jax_enable_x64", True)
    fm.cpu_defaults()
    bases = {"eigenfunctions": False, "attachment": "auto"}
    runs = {name: (compile_forest(p := parts(att, plain=False)), p) for name, att in bases.items()}
    res = {name: [errors(model, p, M, J) for M, J in SETS] for name, (model, p) in runs.items()}
    counts = {"tip_y": "6 bend_y", "tip_z": "6 bend_z", "mid": "6 bend_y", "two": "7 bend_y", "axial": "5 axial",
              "torsion": "5 torsion"}
    print(f"Largest error (%) of the first three frequencies over (M, J) in {SETS}:")
    print("| part | shapes | eigenfunctions only | with attachment shapes |")
    print("|---|---|---|---|")
    for part in res["attachment"][0]:
        cells = [", ".join(f"{100 * e:.2g}" for e in np.abs([r[part] for r in res[name]]).max(0)) for name in bases]
        print(f"| {part} | {counts[part]} | {cells[0]} | {cells[1]} |")
    print("\nTip body, errors (%) by the number n of shapes (NumPy reduction of the discretisation):")
    print("| (M, J) | n | eigenfunctions only | n - 2 eigenfunctions + 2 attachment shapes |")
    print("|---|---|---|---|")
    for M, J in ((0.5, 0.0), (0.5, 0.02)):
        exact = exact_tip(M, J)
        for n in (3, 4, 5, 6):
            cells = [", ".join(f"{100 * e:.2g}" for e in ritz_frequencies(
                fm.Beam("beam", L, **SECTION, bending_y=n, attachment_shapes=att), [(L, M, J)], ()) / exact - 1)
                for att in (False, True)]
            print(f"| ({M}, {J}) | {n} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    _table()
