"""LQR: the seed's Table 2b and Table 5b gains from Tables 2a / 5a, and the stiffness facts."""

import numpy as np
import pytest

from slewgear import ArticulatedBeams, BeamParams, SingleBeam, design_gain, lqr, paper


@pytest.fixture(scope="module")
def single():
    return design_gain(SingleBeam(BeamParams()), paper.TABLE2A_Q, paper.TABLE2A_R)


@pytest.fixture(scope="module")
def two():
    return design_gain(ArticulatedBeams(BeamParams(n_modes=2)), paper.TABLE5A_Q, paper.TABLE5A_R)


@pytest.mark.parametrize("k", range(8), ids=[f"G[{k}]" for k in range(8)])
def test_table2b_element(single, k):
    """Table 2b prints 4 decimals; the pinned tolerance 5e-4 allows rounding plus margin."""
    assert abs(single.G[0, k] - paper.TABLE2B_G[0, k]) <= paper.TABLE2B_TOL


@pytest.mark.parametrize("i, k", [(i, k) for i in range(2) for k in range(12)],
                         ids=[f"G[{i},{k}]" for i in range(2) for k in range(12)])
def test_table5b_element(two, i, k):
    """Pinned 1e-2: the two-beam M as printed reproduces Table 5b to about 6e-3 at worst."""
    assert abs(two.G[i, k] - paper.TABLE5B_G[i, k]) <= paper.TABLE5B_TOL


def test_sign_convention(single):
    assert single.G[0, 0] < 0  # Table 2b's G has -0.8944 on the angle
    np.testing.assert_allclose(single.G, -single.K)
    # -K00 = -sqrt(Q00/R) exactly for a pure-angle integrator channel
    assert single.G[0, 0] == pytest.approx(-np.sqrt(80 / 100), rel=1e-9)


def test_closed_loop_is_stable_and_stiff(single, two):
    assert np.all(single.poles.real < 0) and np.all(two.poles.real < 0)
    # "Stiffness" in the spec: a pole near 4,300 rad/s (single, circular), 1,350 (two beams)
    assert abs(single.poles[-1]) == pytest.approx(4300, rel=0.02)
    assert abs(two.poles[-1]) == pytest.approx(1350, rel=0.02)


def test_lqr_double_integrator_analytic():
    r = lqr([[0, 1], [0, 0]], [[0], [1]], np.diag([4.0, 1.0]), [[1.0]])
    # K = [sqrt(q1/r), sqrt(q2/r + 2 sqrt(q1/r))]
    np.testing.assert_allclose(r.K, [[2.0, np.sqrt(1 + 4.0)]], rtol=1e-12)


def test_lqr_rejects_bad_shapes_and_weights():
    with pytest.raises(ValueError, match="expected A 2x2"):
        lqr(np.eye(3), [[0], [1]], np.eye(2), [[1.0]])
    with pytest.raises(ValueError, match="R: expected a positive definite"):
        lqr([[0, 1], [0, 0]], [[0], [1]], np.eye(2), [[0.0]])


# Weights at the corners of the two-beam study's boxes before ed16b49 (Q[5] and Q[9..12] at 1e7,
# Q[3], Q[4], Q[6] at 1e-5; the convex gear families search these boxes again, the others wider):
# at R[2] = 10**log10(5e4) (what a log-scaled variable at its 5e4 bound gives) scipy's balanced
# Riccati solve gives up ("too far from generalized Schur form"). Such knife-edge weights are rare
# (1 of 2,000 R[2] values here, 1 of 8,755 designs in the two-beam study) but an NSGA-II search
# that sits on its bounds meets them.
CORNER_Q = np.diag([0.25, 0.1, 1e-5, 1e-5, 1e7, 1e-5, 0.25, 0.1, 1e7, 1e7, 1e7, 1e7])
CORNER_R2 = 49999.99999999999


def test_lqr_solves_a_corner_that_the_balanced_riccati_solve_gives_up_on():
    from scipy.linalg import solve_continuous_are

    A, B = ArticulatedBeams(BeamParams(n_modes=2)).linearized()
    R = np.diag([500.0, CORNER_R2])
    try:
        solve_continuous_are(A, B, CORNER_Q, R)
        pytest.skip("this scipy/LAPACK solves the corner with balancing; the retry is covered by "
                    "test_lqr_retries_without_balancing_and_keeps_only_a_true_solution")
    except (ValueError, np.linalg.LinAlgError) as exc:
        assert "Schur" in str(exc)
    r = lqr(A, B, CORNER_Q, R)
    assert np.all(r.poles.real < 0)
    # The gain is continuous in the weights: 2 % either side of R[2], where the balanced solve
    # works, the gains differ by 0.2 % of their size (1e-2 leaves a factor 5).
    for r2 in (4.9e4, 5.1e4):
        near = lqr(A, B, CORNER_Q, np.diag([500.0, r2]))
        assert np.abs(near.K - r.K).max() < 1e-2 * np.abs(r.K).max()


def test_lqr_retries_without_balancing_and_keeps_only_a_true_solution(monkeypatch):
    from scipy.linalg import solve_continuous_are

    import slewgear.regulator as regulator

    A, B = ArticulatedBeams(BeamParams(n_modes=2)).linearized()
    Q, R = paper.TABLE5A_Q, paper.TABLE5A_R
    expected = lqr(A, B, Q, R)
    calls = []

    def balancing_fails(*args, balanced=True):
        calls.append(balanced)
        if balanced:
            raise ValueError("too far from generalized Schur form")
        return solve_continuous_are(*args, balanced=False)

    monkeypatch.setattr(regulator, "solve_continuous_are", balancing_fails)
    np.testing.assert_allclose(lqr(A, B, Q, R).K, expected.K, rtol=1e-8)
    assert calls == [True, False]

    # an unbalanced "solution" 0.1 % off is refused, not used
    monkeypatch.setattr(regulator, "solve_continuous_are",
                        lambda *a, balanced=True: (_ for _ in ()).throw(ValueError("Schur"))
                        if balanced else 1.001 * solve_continuous_are(*a, balanced=False))
    with pytest.raises(np.linalg.LinAlgError, match=r"backward error of .* \(at most 1e-10"):
        lqr(A, B, Q, R)


def test_lqr_refuses_a_pair_with_no_stabilising_solution():
    # an unstable mode the input cannot reach: no stabilising P exists, balanced or not
    with pytest.raises(np.linalg.LinAlgError):
        lqr([[1.0, 0.0], [0.0, -1.0]], [[0.0], [1.0]], np.eye(2), [[1.0]])


# -- the drive plant (the regulator designed on what it commands) --------------------------------

def _dc_motor():
    from slewgear.params import TABLE1A_MOTOR
    return TABLE1A_MOTOR


def test_the_drive_plant_scales_the_inputs_damps_the_joint_and_adds_the_rotor():
    from slewgear.drive import drive_coefficients, linearized_drive_plant
    from slewgear.gears import HyperbolicGear

    sb, motor = SingleBeam(BeamParams()), _dc_motor()
    gear = HyperbolicGear(0.153083, 1.81478)
    ratio, slope = gear.ratio_and_slope(0.0)
    b, c, j = drive_coefficients(motor, ratio, slope, 0.0)
    A, B = linearized_drive_plant(sb, [gear], [motor])
    A0, B0 = sb.linearized([j])
    n = sb.n_dof
    np.testing.assert_allclose(B, B0 * b, rtol=1e-14)
    expected = A0.copy()
    expected[n:, n] -= B0[n:, 0] * c     # only the joint rate's column moves
    np.testing.assert_allclose(A, expected, rtol=1e-14)
    # the ideal drive at this gear: tau = E / N_g, no rotor, no damping
    Ai, Bi = linearized_drive_plant(sb, [gear])
    np.testing.assert_allclose(Ai, sb.linearized()[0], rtol=1e-14)
    np.testing.assert_allclose(Bi, sb.linearized()[1] / ratio, rtol=1e-14)


def test_a_gain_designed_on_the_dc_plant_places_its_lqr_poles_there():
    """The unit-torque design knows neither the back-emf damping nor the rotor, so on the DC
    plant its poles are not the ones it was designed for; the drive design's are."""
    from slewgear.drive import linearized_drive_plant
    from slewgear.gears import CircularGear
    from slewgear.regulator import design_drive_gain

    sb, motor, gear = SingleBeam(BeamParams()), _dc_motor(), CircularGear()
    A, B = linearized_drive_plant(sb, [gear], [motor])
    drive = design_drive_gain(sb, [gear], paper.TABLE2A_Q, paper.TABLE2A_R, motors=[motor])
    seed = design_gain(sb, paper.TABLE2A_Q, paper.TABLE2A_R)

    def poles(G):
        p = np.linalg.eigvals(A + B @ G)
        return p[np.argsort(np.abs(p))]

    np.testing.assert_allclose(poles(drive.G), drive.poles, rtol=1e-8)
    assert np.all(drive.poles.real < 0)
    assert not np.allclose(poles(seed.G), seed.poles, rtol=1e-2)
    # the motor damps the hub itself, so the drive design asks for less rate feedback
    n = sb.n_dof
    assert abs(drive.G[0, n]) < 0.8 * abs(seed.G[0, n])


def test_the_drive_plant_wants_one_gear_and_motor_per_joint():
    from slewgear.drive import linearized_drive_plant
    from slewgear.gears import CircularGear

    with pytest.raises(ValueError, match="one gear"):
        linearized_drive_plant(ArticulatedBeams(BeamParams(n_modes=2)), [CircularGear()])
