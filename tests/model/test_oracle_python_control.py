"""Second implementations as oracles: python-control state space and the lumped R-I-C network."""

import control
import numpy as np
import pytest
from _tolerances import assert_rel_close

from hisrig.model import frequency_response
from hisrig.model.lumped import lumped_model
from hisrig.model.params import default_rig


def _independent_conventional_ss(m_s, inertia, m_w, b, ks, cs, kt, ct):
    """A half car without HIS written out by hand, states [q, q'], inputs [yg1, yg2, yg1', yg2']."""
    M = np.diag([m_s, inertia, m_w, m_w])
    K = np.array(
        [
            [2 * ks, 0, -ks, -ks],
            [0, 2 * ks * b**2, -ks * b, ks * b],
            [-ks, -ks * b, ks + kt, 0],
            [-ks, ks * b, 0, ks + kt],
        ]
    )
    C = np.array(
        [
            [2 * cs, 0, -cs, -cs],
            [0, 2 * cs * b**2, -cs * b, cs * b],
            [-cs, -cs * b, cs + ct, 0],
            [-cs, cs * b, 0, cs + ct],
        ]
    )
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((4, 4)), np.eye(4)], [-Minv @ K, -Minv @ C]])
    Bf = np.zeros((4, 4))
    Bf[2, 0] = kt
    Bf[3, 1] = kt
    Bf[2, 2] = ct
    Bf[3, 3] = ct
    B = np.vstack([np.zeros((4, 4)), Minv @ Bf])
    Cm = np.hstack([np.eye(4), np.zeros((4, 4))])
    return control.ss(A, B, Cm, np.zeros((4, 4)))


def test_conventional_suspension_against_python_control():
    m_s, inertia, m_w, b, ks, cs, kt, ct = 1100.0, 450.0, 50.0, 0.75, 25000.0, 1800.0, 250000.0, 120.0
    rig = default_rig().with_values(
        {
            "hydraulics.arrangement": "none",
            "vehicle.spring_damping": [cs, cs],
            "vehicle.tyre_damping": [ct, ct],
        }
    )
    f = np.geomspace(0.1, 100, 200)
    w = 2 * np.pi * f
    sys = _independent_conventional_ss(m_s, inertia, m_w, b, ks, cs, kt, ct)
    resp = sys(1j * w)  # (4 outputs, 4 inputs, n)
    # displacement input y_g with y_g' = s y_g
    h_left = resp[:, 0, :] + 1j * w * resp[:, 2, :]
    fr = frequency_response(rig, f)
    for k, name in enumerate(["bounce", "roll", "wheel_disp_left", "wheel_disp_right"]):
        assert_rel_close(fr.get(name, "road_left"), h_left[k], 1e-8, f"{name} vs python-control")


@pytest.mark.parametrize("line_model", ["linear-friction", "lossless"])
@pytest.mark.parametrize("arrangement", ["anti-oppositional", "anti-synchronous"])
def test_lumped_network_converges_to_the_distributed_model(line_model, arrangement):
    rig = default_rig().with_values({"hydraulics.fluid.line_model": line_model, "hydraulics.arrangement": arrangement})
    lm = lumped_model(rig, segments_per_metre=20)
    f = np.geomspace(0.2, 40, 40)
    h = lm.frequency_response(f)
    fr = frequency_response(rig, f)
    for name in ("bounce", "roll", "wheel_disp_left", "susp_defl_right", "pressure_left_top", "pressure_right_bottom"):
        i = lm.output_names.index(name)
        assert_rel_close(h[i, 0], fr.get(name, "road_left"), 2e-3, f"lumped {name}")


def test_lumped_model_with_bushing_matches():
    rig = default_rig().with_values(
        {"hydraulics.fluid.line_model": "linear-friction", "bushing.stiffness": 4e5, "bushing.damping": 800.0}
    )
    lm = lumped_model(rig, segments_per_metre=15)
    f = np.geomspace(0.3, 40, 40)
    h = lm.frequency_response(f)
    fr = frequency_response(rig, f)
    for name in ("bounce", "roll", "wheel_disp_left"):
        assert_rel_close(h[lm.output_names.index(name), 0], fr.get(name, "road_left"), 3e-3, name)


def test_frequency_response_data_interop():
    f = np.geomspace(0.5, 20, 30)
    fr = frequency_response(default_rig(), f, outputs=["bounce", "roll"])
    frd = fr.to_control()
    assert isinstance(frd, control.FrequencyResponseData)
    assert frd.ninputs == 2 and frd.noutputs == 2
    val = frd.eval(2 * np.pi * f[3])
    assert np.allclose(val[0, 0], fr.get("bounce")[3])


def test_lumped_state_space_interop():
    rig = default_rig().with_values({"hydraulics.fluid.line_model": "linear-friction"})
    lm = lumped_model(rig, segments_per_metre=20)
    ss = lm.to_control()
    assert isinstance(ss, control.StateSpace)
    f = np.array([1.0, 5.0])
    resp = ss(2j * np.pi * f)
    assert np.allclose(resp, lm.frequency_response(f))
    poles = np.sort_complex(control.poles(ss))
    assert np.allclose(np.sort_complex(lm.eigenvalues()), poles)


def test_lumped_network_with_valves_and_accumulator_moved_along_the_line():
    # elements at arbitrary positions: the line is split there in both implementations
    rig = default_rig().with_values(
        {
            "hydraulics.fluid.line_model": "linear-friction",
            "hydraulics.valves.cylinder_position": 0.3,
            "hydraulics.accumulator.position": 1.45,
        }
    )
    lm = lumped_model(rig, segments_per_metre=20)
    f = np.geomspace(0.2, 40, 30)
    h = lm.frequency_response(f)
    fr = frequency_response(rig, f)
    for name in ("bounce", "roll", "wheel_disp_right", "pressure_left_top", "pressure_right_top"):
        assert_rel_close(h[lm.output_names.index(name), 0], fr.get(name, "road_left"), 3e-3, f"moved elements: {name}")
    base = frequency_response(default_rig().with_values({"hydraulics.fluid.line_model": "linear-friction"}), f)
    assert not np.allclose(fr.get("pressure_left_top"), base.get("pressure_left_top"), rtol=1e-3)
