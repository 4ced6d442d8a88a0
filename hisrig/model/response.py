"""Forced vibration: frequency responses of every contract output to both ground inputs (docs/impedance-model.md §5.1)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from hisrig._typing import ComplexArray, FloatArray
from hisrig.errors import ModelError
from hisrig.model.params import RigParams
from hisrig.model.system import PORT_NAMES, HalfCarModel

INPUTS: tuple[str, str] = ("road_left", "road_right")
"""Ground (wheel-pad) displacement inputs [m]."""

MECHANICAL_OUTPUTS: dict[str, str] = {
    "bounce": "m/m",
    "roll": "rad/m",
    "bounce_acc": "(m/s^2)/m",
    "roll_acc": "(rad/s^2)/m",
    "body_disp_left": "m/m",
    "body_disp_right": "m/m",
    "body_acc_left": "(m/s^2)/m",
    "body_acc_right": "(m/s^2)/m",
    "wheel_disp_left": "m/m",
    "wheel_disp_right": "m/m",
    "susp_defl_left": "m/m",
    "susp_defl_right": "m/m",
    "tyre_force_left": "N/m",
    "tyre_force_right": "N/m",
}
PRESSURE_OUTPUTS: dict[str, str] = {f"pressure_{p}": "Pa/m" for p in PORT_NAMES}
FLOW_OUTPUTS: dict[str, str] = {
    **{f"flow_valve_{p}": "(m^3/s)/m" for p in PORT_NAMES},
    "flow_valve_accumulator_a": "(m^3/s)/m",
    "flow_valve_accumulator_b": "(m^3/s)/m",
}
OUTPUT_UNITS: dict[str, str] = {**MECHANICAL_OUTPUTS, **PRESSURE_OUTPUTS, **FLOW_OUTPUTS}
"""Every output of :func:`frequency_response` with its unit (per metre of ground input)."""

DEFAULT_OUTPUTS: tuple[str, ...] = tuple(MECHANICAL_OUTPUTS) + tuple(PRESSURE_OUTPUTS)


@dataclass(frozen=True, slots=True)
class FrequencyResponse:
    """Frequency responses of a rig.

    Attributes
    ----------
    f_hz : float array, shape (n_f,)
        Frequencies [Hz].
    outputs : tuple of str
        Output names (see :data:`OUTPUT_UNITS`).
    inputs : tuple of str
        ``("road_left", "road_right")``.
    h : complex array, shape (n_out, n_in, n_f)
        Response per metre of ground displacement, ``s = j 2 pi f``, time dependence ``e^{+j w t}``.
    """

    f_hz: FloatArray
    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    h: ComplexArray

    def get(self, output: str, input: str = "road_left") -> ComplexArray:
        """The response of one output to one input, shape ``(n_f,)``."""
        try:
            i = self.outputs.index(output)
        except ValueError:
            raise KeyError(f"{output=} not computed; available: {', '.join(self.outputs)}") from None
        try:
            j = self.inputs.index(input)
        except ValueError:
            raise KeyError(f"{input=} is not one of {self.inputs}") from None
        return self.h[i, j]

    def units(self, output: str) -> str:
        """Unit of an output."""
        return OUTPUT_UNITS[output]

    def to_dict(self) -> dict[str, Any]:
        """The contract JSON shape ``{"f_hz", "frf": {OUT: {IN: {"re", "im"}}}}``."""
        return {
            "f_hz": self.f_hz.tolist(),
            "frf": {
                out: {
                    inp: {"re": self.h[i, j].real.tolist(), "im": self.h[i, j].imag.tolist()}
                    for j, inp in enumerate(self.inputs)
                }
                for i, out in enumerate(self.outputs)
            },
        }

    def to_control(self, outputs: Sequence[str] | None = None) -> Any:
        """As a ``control.FrequencyResponseData`` (python-control, the ``[control]`` extra).

        The FRD has ``omega = 2 pi f_hz`` [rad/s], inputs ``road_left``/``road_right`` and the
        selected outputs (default: all).
        """
        try:
            import control
        except ImportError as err:  # pragma: no cover - depends on the environment
            raise ModelError(
                "python-control is not installed: pip install 'hisrig[control]'"
            ) from err
        names = list(outputs) if outputs is not None else list(self.outputs)
        idx = [self.outputs.index(n) for n in names]
        return control.FrequencyResponseData(
            self.h[idx], 2.0 * math.pi * self.f_hz, inputs=list(self.inputs), outputs=names
        )


def frequency_response(
    rig: RigParams | HalfCarModel,
    f_hz: ArrayLike,
    *,
    outputs: Sequence[str] | None = None,
) -> FrequencyResponse:
    """Frequency responses of the half-car to left and right ground inputs.

    Parameters
    ----------
    rig : RigParams or HalfCarModel
        The rig (a prepared :class:`HalfCarModel` avoids re-building it in loops).
    f_hz : array_like, shape (n_f,)
        Frequencies [Hz], all > 0.
    outputs : sequence of str, optional
        Outputs to compute (default :data:`DEFAULT_OUTPUTS`; valve flows on request).

    Returns
    -------
    FrequencyResponse

    Notes
    -----
    ``H_X = D(s)^-1 E (K_t + s C_t)`` and the outputs of docs/impedance-model.md §5.1; fluid pressures
    ``P = s Z_sys G Delta_s`` with the strut's own extension ``Delta_s`` (the bushing rule).  All
    frequencies are solved at once (batched ``numpy.linalg.solve``).
    """
    model = rig if isinstance(rig, HalfCarModel) else HalfCarModel(rig)
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f"f_hz must be a non-empty 1-D array, got shape {f.shape}")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError("f_hz must be finite and > 0 [Hz]")
    names = tuple(outputs) if outputs is not None else DEFAULT_OUTPUTS
    unknown = [n for n in names if n not in OUTPUT_UNITS]
    if unknown:
        raise ValueError(f"unknown outputs {unknown}; valid: {', '.join(OUTPUT_UNITS)}")
    model.rig.hydraulics.warn_bottomed_accumulator(stacklevel=2)
    s = 2j * np.pi * f
    cms = model.circuit_models(s) if model.circuits else []
    m = model.mech
    z_sys: ComplexArray | None = None
    h_hyd: ComplexArray | None = None
    k_eff: ComplexArray | None = None
    if cms:
        z_sys = model.fluid_impedance(s, cms)
        h_hyd = model.hydraulic_matrix(s, z_sys)
        k_eff = model.strut_stiffness(s, h_hyd)
    d = model.dynamic_matrix(s, k_eff)
    rhs = model.input_matrix(s)
    try:
        hx = np.linalg.solve(d, rhs)  # (n, 4, 2)
    except np.linalg.LinAlgError as err:
        raise ModelError(f"D(s) is singular at some frequency: {err}") from err
    s2 = (s**2)[:, None]
    b1, b2 = model.rig.vehicle.half_track
    defl = m.L @ hx  # (n, 2, 2)
    out: dict[str, ComplexArray] = {}
    want = set(names)
    out["bounce"], out["roll"] = hx[:, 0], hx[:, 1]
    out["bounce_acc"], out["roll_acc"] = s2 * hx[:, 0], s2 * hx[:, 1]
    out["body_disp_left"] = hx[:, 0] + b1 * hx[:, 1]
    out["body_disp_right"] = hx[:, 0] - b2 * hx[:, 1]
    out["body_acc_left"] = s2 * out["body_disp_left"]
    out["body_acc_right"] = s2 * out["body_disp_right"]
    out["wheel_disp_left"], out["wheel_disp_right"] = hx[:, 2], hx[:, 3]
    out["susp_defl_left"], out["susp_defl_right"] = defl[:, 0], defl[:, 1]
    kts = m.kt[None, :] + s[:, None] * m.ct[None, :]
    eye = np.eye(2)[None]
    tyre = kts[:, :, None] * (eye - hx[:, 2:4, :])
    out["tyre_force_left"], out["tyre_force_right"] = tyre[:, 0], tyre[:, 1]
    if want & (set(PRESSURE_OUTPUTS) | set(FLOW_OUTPUTS)):
        q_ports = np.zeros((s.size, 4, 2), dtype=complex)
        p_ports = np.zeros((s.size, 4, 2), dtype=complex)
        flows: dict[str, ComplexArray] = {k: np.zeros((s.size, 2), dtype=complex) for k in FLOW_OUTPUTS}
        if cms and z_sys is not None and h_hyd is not None:
            strut = model.bushing_transfer(s, h_hyd) @ defl
            q_ports = s[:, None, None] * (m.G @ strut)
            p_ports = z_sys @ q_ports
            if want & set(FLOW_OUTPUTS):
                for cm in cms:
                    a, b = cm.layout.ports
                    for j in range(2):
                        fl = cm.element_flows(p_ports[:, a, j], q_ports[:, a, j])
                        flows[f"flow_valve_{PORT_NAMES[a]}"][:, j] = fl["valve_a"]
                        flows[f"flow_valve_{PORT_NAMES[b]}"][:, j] = fl["valve_b"]
                        acc_key = f"flow_valve_accumulator_{cm.layout.name.lower()}"
                        if "accumulator" in fl:
                            flows[acc_key][:, j] = fl["accumulator"]
        for k, name in enumerate(PORT_NAMES):
            out[f"pressure_{name}"] = p_ports[:, k]
        out.update(flows)
    h = np.stack([out[n].T for n in names])  # (n_out, 2, n_f)
    return FrequencyResponse(f, names, INPUTS, np.ascontiguousarray(h))
