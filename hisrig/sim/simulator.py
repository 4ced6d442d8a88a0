"""The simulated half-car HIS rig: a nonlinear time-domain model behind :class:`RigSimulator`.

Physics (sign conventions of docs/impedance-model.md §2: x = [y_s, θ, y_1, y_2], + up, θ + left side up,
Δ = L x strut extension; docs/contract.md §1.3 topology):

- **Mechanics**: sprung mass in bounce and roll, two unsprung masses, support springs with optional
  parallel damping, tyre springs (and dampers) to the wheel pads with unilateral contact
  (``simulator.tyre_lift_off``), optional series top-mount bushing (``[bushing]``, with a small
  moving strut mass ``simulator.strut_mass``), smoothed Coulomb seal friction per cylinder.
- **Fluid** (:mod:`hisrig.sim.network`): two circuits of lumped line segments (inertance, laminar
  friction, frequency-dependent friction for the ``dissipative`` line model, compliance A·ℓ/β),
  chamber volumes that change with piston travel (compliance V(x)/β), quadratic damper valves with a
  laminar region (:mod:`hisrig.sim.valves`) at the cylinder ports and at each accumulator, and
  polytropic gas accumulators ``p V^n = const`` (absolute pressure, gauge + 101325 Pa).
- **Statics**: the state is written as perturbations about the static equilibrium: the support
  springs, the tyres and the static strut force p̄·A_rod carry the weights, so the simulator starts
  at rest exactly on a fixed point (all dynamic pressures zero, gas at its mean volume).
- **Actuators**: a servo-hydraulic position loop under the left pad (and the right pad when
  ``simulator.right_pad_driven``): proportional gain 2π·``actuator_bandwidth``, a second-order servo
  valve whose spool travel is limited (flow saturation: pad speed <= ``actuator_max_velocity``), a
  stroke limit, and a load cell under the pad mass.
- **Sensors**: every canonical signal of docs/contract.md §2, with noise, offsets and an optional
  2nd-order Butterworth anti-alias filter (continuous, discretised exactly at the time step),
  deterministic per seed.

The integrator is described in :mod:`hisrig.sim._kernel`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from hisrig.model.params import RigParams
from hisrig.sim import _kernel as K
from hisrig.sim.config import SENSOR_SIGNALS, SimulatorConfig, simulator_config
from hisrig.sim.network import FluidNetwork, build_network

GRAVITY = 9.80665
"""Standard gravity [m/s²]."""

VAPOUR_PRESSURE_GAUGE = -1.0e5
"""Gauge pressure below which a node is flagged as cavitating [Pa]."""

_NOISE_GROUP = {
    "road_left": "noise_displacement",
    "road_right": "noise_displacement",
    "actuator_force": "noise_force",
    "body_disp_left": "noise_displacement",
    "body_disp_right": "noise_displacement",
    "body_acc_left": "noise_acceleration",
    "body_acc_right": "noise_acceleration",
    "wheel_disp_left": "noise_displacement",
    "wheel_disp_right": "noise_displacement",
    "pressure_left_top": "noise_pressure",
    "pressure_left_bottom": "noise_pressure",
    "pressure_right_top": "noise_pressure",
    "pressure_right_bottom": "noise_pressure",
    "oil_temperature": "noise_temperature",
    "actuator_position": "noise_displacement",
}

FAULTS = ("cavitation", "flow_saturation", "end_stop", "stroke_limit", "tyre_lift_off")
"""Physical fault names :attr:`RigSimulator.fault` can take, highest priority first."""

_run = K.run
_run_read = K.run_read
_floor = math.floor
_P_TGT_L = K.P_TGT_L
_H_SETPOINT = K.H_SETPOINT


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """Onset of a physical fault condition: ``name`` at simulated time ``t`` [s]."""

    t: float
    name: str


class RigSimulator:
    """The nonlinear simulated half-car HIS rig (pure numpy/scipy/numba, no CAN).

    Parameters
    ----------
    rig : RigParams
        The rig; its optional ``[simulator]`` table is read by
        :func:`hisrig.sim.config.simulator_config`.
    seed : int
        Seed of the sensor noise (``np.random.default_rng(seed)``); same seed and same calls give
        bit-identical samples.

    Attributes
    ----------
    rig : RigParams
    config : SimulatorConfig
        The validated ``[simulator]`` table.
    network : FluidNetwork
        The lumped fluid network (nodes, line segments, valves, gas volumes).
    fault : str or None
        The highest-priority physical fault condition during the last :meth:`advance` (one of
        :data:`FAULTS`), None when there was none; it clears when the condition ends.
    fault_log : list of FaultEvent
        Onset time of every fault condition.

    Notes
    -----
    Simulated time is quantised to the time step (``simulator.time_step``, divided by an integer
    when the rig's fastest oscillation needs it, see :meth:`highest_frequency`); :meth:`advance`
    never passes ``t_end``.  :meth:`advance_and_read` is :meth:`advance` plus :meth:`read_sensor_array`
    in one compiled call (the per-tick path of the simulated bus).
    The first call compiles the integrator (numba, cached on disk afterwards).
    """

    def __init__(self, rig: RigParams, *, seed: int = 0) -> None:
        self.rig = rig
        self.config: SimulatorConfig = simulator_config(rig)
        cfg = self.config
        self.network: FluidNetwork = build_network(rig, cfg)
        self._dt = cfg.time_step  # may be divided by an integer in _check_stability
        self._step = 0
        self._rng = np.random.default_rng(seed)
        self._sigma = np.array([getattr(cfg, _NOISE_GROUP[n]) if n in _NOISE_GROUP else 0.0 for n in SENSOR_SIGNALS])
        self._offset = np.array([cfg.sensor_offsets.get(n, 0.0) for n in SENSOR_SIGNALS])
        self.fault: str | None = None
        self.fault_log: list[FaultEvent] = []
        self._stroke_fault: str | None = None  # a target was clipped since the last advance
        self._active: set[str] = set()  # the fault conditions of the last advance
        self._faults_pending = False  # _stroke_fault or _active: the next advance updates the faults
        self._build_parameters()
        self._check_stability()
        self._reset_state()

    # ------------------------------------------------------------------ construction
    def _build_parameters(self) -> None:
        rig, cfg, net = self.rig, self.config, self.network
        v = rig.vehicle
        h = rig.hydraulics
        par = np.zeros(K.N_PAR)
        par[K.P_MS], par[K.P_IS] = v.sprung_mass, v.roll_inertia
        par[K.P_M1], par[K.P_M2] = v.unsprung_mass
        b1, b2 = v.half_track
        par[K.P_B1], par[K.P_B2] = b1, b2
        par[K.P_KS1], par[K.P_KS2] = v.spring_stiffness
        par[K.P_CS1], par[K.P_CS2] = v.spring_damping
        par[K.P_KT1], par[K.P_KT2] = v.tyre_stiffness
        par[K.P_CT1], par[K.P_CT2] = v.tyre_damping
        # static contact loads: the body weight shared by moments about the mass centre
        w_body = v.sprung_mass * GRAVITY
        par[K.P_T1] = w_body * b2 / (b1 + b2) + v.unsprung_mass[0] * GRAVITY
        par[K.P_T2] = w_body * b1 / (b1 + b2) + v.unsprung_mass[1] * GRAVITY
        hyd = h.arrangement != "none"
        par[K.P_FC] = cfg.seal_friction if hyd else 0.0
        par[K.P_VEPS] = cfg.seal_friction_velocity
        par[K.P_LIFT] = 1.0 if cfg.tyre_lift_off else 0.0
        par[K.P_RIGID] = 1.0 if rig.bushing.rigid else 0.0
        par[K.P_KB], par[K.P_CB], par[K.P_MB] = (
            rig.bushing.stiffness,
            rig.bushing.damping,
            cfg.strut_mass,
        )
        par[K.P_KP] = 2.0 * math.pi * cfg.actuator_bandwidth
        par[K.P_WSV] = 2.0 * math.pi * cfg.servo_valve_frequency
        par[K.P_ZSV] = cfg.servo_valve_damping
        par[K.P_VMAX] = cfg.actuator_max_velocity
        par[K.P_STROKE] = cfg.actuator_stroke
        par[K.P_MPAD] = cfg.pad_mass
        par[K.P_RDRIVEN] = 1.0 if cfg.right_pad_driven else 0.0
        par[K.P_BETA] = h.fluid.bulk_modulus
        par[K.P_PBAR_ABS] = net.gas_pbar_abs
        par[K.P_NPOLY] = net.polytropic_index
        par[K.P_TOFF] = -1.0
        par[K.P_ENABLED] = 1.0
        par[K.P_CTH], par[K.P_HLOSS], par[K.P_TAMB] = (
            cfg.oil_heat_capacity,
            cfg.oil_heat_loss,
            cfg.oil_temperature,
        )
        if cfg.anti_alias_cutoff > 0:
            wc = 2.0 * math.pi * cfg.anti_alias_cutoff
            a = np.array([[0.0, 1.0], [-wc * wc, -math.sqrt(2.0) * wc]])
            phi = scipy.linalg.expm(a * self._dt)
            gam = np.linalg.solve(a, (phi - np.eye(2)) @ np.array([0.0, wc * wc]))
            par[K.P_AA_ON] = 1.0
            par[K.P_AA_P00], par[K.P_AA_P01], par[K.P_AA_P10], par[K.P_AA_P11] = phi.ravel()
            par[K.P_AA_G0], par[K.P_AA_G1] = gam
        par[K.P_PBAR] = h.mean_pressure if hyd else 0.0
        par[K.P_G] = GRAVITY
        par[K.P_PVAP] = VAPOUR_PRESSURE_GAUGE
        par[K.P_VFLOOR] = 1.0e-7
        par[K.P_DT] = self._dt
        self._par = par
        dt = self._dt
        self._fr_alpha = 1.0 / (1.0 + dt * net.fr_b)
        self._fr_beta = dt * net.fr_b / (1.0 + dt * net.fr_b)
        ri_sum = (net.link_ri * (1.0 - self._fr_beta)[None, :]).sum(axis=1) if net.link_i.size else np.zeros(0)
        self._link_den = 1.0 + dt * (net.link_r + ri_sum) / np.where(net.link_i > 0, net.link_i, 1.0)

    def highest_frequency(self) -> float:
        """Estimate of the fastest explicitly integrated oscillation ω_max [rad/s].

        Line segments (√2 × the two-node frequency of each link, an upper bound of the chain's
        highest mode), the wheel and strut-top masses against tyre, spring, bushing and the
        chamber oil columns with closed valves, and the viscous rate of the smoothed seal friction.
        The scheme is stable for ω_max·dt below about 2.5
        with this (conservative) estimate: 8 segments per metre at dt = 1e-4 s (2.49) ran stable,
        9 (2.80) did not; :class:`RigSimulator` divides ``simulator.time_step``
        by the smallest integer that keeps ω_max·dt below 2.2.
        """
        net, rig = self.network, self.rig
        beta = rig.hydraulics.fluid.bulk_modulus
        c = net.node_c0.copy()
        for k in range(4):
            if net.port_node[k] >= 0:
                c[net.port_node[k]] += net.port_v0[k] / beta
        w = [0.0]
        for a, b, inert in zip(net.link_a, net.link_b, net.link_i, strict=True):
            w.append(math.sqrt(2.0 * (1.0 / c[a] + 1.0 / c[b]) / inert))
        k_ch = [
            sum(net.port_g[k] ** 2 * beta / net.port_v0[k] for k in (2 * i, 2 * i + 1) if net.port_node[k] >= 0)
            for i in range(2)
        ]
        v = rig.vehicle
        # the smoothed seal friction acts as a viscous rate F_c/(v_eps m) near zero velocity; an
        # explicit rate r is stable for r·dt < 2, like an oscillator with ω = r
        c_seal = self.config.seal_friction / self.config.seal_friction_velocity if net.port_node.max() >= 0 else 0.0
        for i in range(2):
            k_wheel = v.tyre_stiffness[i] + v.spring_stiffness[i] + k_ch[i]
            w.append(math.sqrt(k_wheel / v.unsprung_mass[i]))
            w.append(c_seal / v.unsprung_mass[i])
            if not rig.bushing.rigid:
                w.append(math.sqrt((rig.bushing.stiffness + k_ch[i]) / self.config.strut_mass))
                w.append(c_seal / self.config.strut_mass)  # (the bushing damper is implicit)
        return max(w)

    def _check_stability(self) -> None:
        """Divide the configured step by the smallest integer that makes ω_max·dt < 2.3."""
        w = self.highest_frequency()
        n_sub = max(1, math.ceil(w * self._dt / 2.2))
        if n_sub > 1:
            self._dt = self.config.time_step / n_sub
            self._par[K.P_DT] = self._dt
            self._build_parameters()

    def _reset_state(self) -> None:
        net = self.network
        nn, ng, nl = net.node_c0.size, net.gas_vbar.size, net.link_a.size
        nt, nv, ngr = net.fr_b.size, net.valve_a.size, net.valve_group_start.size - 1
        regions = K.packed_sizes(nn, ng, nl, nt, nv, ngr)
        sizes = [size for _, size in regions]
        self._st = np.zeros(sum(sizes))
        views = dict(zip([name for name, _ in regions], np.split(self._st, np.cumsum(sizes)[:-1]), strict=True))
        hdr = self._hdr = views["hdr"]
        hdr[[K.H_NN, K.H_NG, K.H_NL, K.H_NT, K.H_NV, K.H_NGR]] = nn, ng, nl, nt, nv, ngr
        views["par"][:] = self._par
        self._par = views["par"]
        self._sm, self._p, self._vg, self._ql = views["sm"], views["p"], views["vg"], views["ql"]
        self._w = views["w"].reshape(nl, nt)
        self._qv = views["qv"]
        self._filt = views["filt"].reshape(K.N_CH, 2)
        self._out = views["out"]
        self._sm[K.S_TEMP] = self.config.oil_temperature
        self._vg[:] = net.gas_vbar
        self._gas_index = [
            (int(net.node_gas[n]), n, "ab"[int(net.node_circuit[n])]) for n in range(nn) if net.node_gas[n] >= 0
        ]
        self._valve_keys = [f"valve_flow_{name}" for name in net.valve_names]
        constants = {
            "node_c0": net.node_c0,
            "port_g": net.port_g,
            "port_v0": net.port_v0,
            "link_i": net.link_i,
            "link_den": self._link_den,
            "link_ri": net.link_ri.ravel(),
            "link_r": net.link_r,
            "fr_alpha": self._fr_alpha,
            "fr_beta": self._fr_beta,
            "valve_k": net.valve_k,
            "valve_qt": net.valve_qt,
            "valve_lin": net.valve_lin,
            "gas_vbar": net.gas_vbar,
            "ch_filtered": K.CH_FILTERED,
            "node_port": net.node_port,
            "node_gas": net.node_gas,
            "port_node": net.port_node,
            "link_a": net.link_a,
            "link_b": net.link_b,
            "valve_a": net.valve_a,
            "valve_b": net.valve_b,
            "group_start": net.valve_group_start,
        }
        for name, values in constants.items():
            if name in K.INT_REGIONS:
                views[name].view(np.int64)[:] = np.asarray(values).astype(np.int64)
            else:
                views[name][:] = np.asarray(values).astype(float)
        self._noise = views["noise"].reshape(K.NOISE_ROWS, K.N_CH)
        hdr[K.H_NOISE_POS] = K.NOISE_ROWS  # no noise drawn yet: the first sample draws a block
        self._out[2] = self._par[K.P_T1] + self.config.pad_mass * GRAVITY
        for k in range(4):
            self._out[9 + k] = self._par[K.P_PBAR] if net.port_node[k] >= 0 else 0.0
        self._out[13] = self.config.oil_temperature
        self._filt[:, 0] = self._out
        self._offset_setpoint = float(self._offset[14])
        hdr[K.H_SETPOINT] = self._offset_setpoint
        self._stroke = self.config.actuator_stroke
        self._values = np.empty(K.N_CH)  # read_sensor_values' sample buffer
        self._checked_out: np.ndarray = self._values  # the last out that advance_and_read or read_sensor_array accepted

    # ------------------------------------------------------------------ interface
    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._step * self._dt

    @property
    def time_step(self) -> float:
        """Integration step [s]."""
        return self._dt

    def advance(self, t_end: float) -> None:
        """Integrate the nonlinear rig up to ``t_end`` [s] (quantised down to the time step).

        Raises
        ------
        ValueError
            If ``t_end`` lies before the current time by more than one step.
        """
        target = math.floor(t_end / self._dt + 1e-6)
        n = target - self._step
        if n <= 0:
            if n < -1:
                raise ValueError(f"{t_end=} lies before the simulated time {self.t!r} s")
            return
        raised = _run(n, self._step, self._st)  # clears the flags first
        t0 = self._step * self._dt
        self._step = target
        if raised or self._faults_pending:
            self._update_faults(t0)

    def advance_and_read(self, t_end: float, out: np.ndarray) -> None:
        """:meth:`advance` to ``t_end`` [s], then :meth:`read_sensor_array` into ``out``, in one compiled call.

        The same numbers, fault bookkeeping and noise as the two calls, bit for bit; the
        simulated bus samples the rig this way once per DAQ tick.

        Parameters
        ----------
        t_end : float
            Time to integrate to [s] (quantised down to the time step, as in :meth:`advance`).
        out : numpy.ndarray
            Writable C-contiguous float64 array of shape ``(len(SENSOR_SIGNALS),)``; receives the
            sample in :data:`SENSOR_SIGNALS` order (SI units, as :meth:`read_sensors`).

        Raises
        ------
        ValueError
            If ``t_end`` lies before the current time by more than one step (nothing is read
            then), or for an ``out`` of another kind.
        """
        step = self._step
        target = _floor(t_end / self._dt + 1e-6)
        n = target - step
        if out is not self._checked_out:
            self._check_out(out)
        if n > 0:
            raised = _run_read(n, step, self._st, out)  # -1: nothing done, a new noise block is due
            if raised < 0:
                raised = self._run_read_refilled(n, step, out)
            self._step = target
            if raised or self._faults_pending:
                self._update_faults(step * self._dt)
        elif n >= -1:
            if _run_read(0, step, self._st, out) < 0:
                self._run_read_refilled(0, step, out)
        else:
            raise ValueError(f"{t_end=} lies before the simulated time {self.t!r} s")

    def _check_out(self, out: np.ndarray) -> None:
        """Accept ``out`` as a sample vector (remembered, so that the next call with it is free)."""
        if not (
            isinstance(out, np.ndarray)
            and out.dtype == np.float64
            and out.shape == (K.N_CH,)
            and out.flags.c_contiguous
            and out.flags.writeable
        ):
            kind = f"{out.dtype} array of shape {out.shape}" if isinstance(out, np.ndarray) else type(out).__name__
            raise ValueError(f"out must be a writable C-contiguous float64 array of shape ({K.N_CH},), not {kind}")
        self._checked_out = out

    def _run_read_refilled(self, n: int, step: int, out: np.ndarray) -> int:
        """:func:`hisrig.sim._kernel.run_read` after it refused: draw the next noise block, run again."""
        self._check_out(out)
        if self._hdr[K.H_NOISE_POS] < K.NOISE_ROWS:  # pragma: no cover - run_read refuses only these two
            raise RuntimeError("run_read refused a valid sample vector with noise rows left")
        self._refill_noise()
        return _run_read(n, step, self._st, out)

    def _update_faults(self, t0: float) -> None:
        """Fault bookkeeping after an :meth:`advance` that started at ``t0`` [s]."""
        sm = self._sm
        active: set[str] = set()
        if self._stroke_fault:
            active.add(self._stroke_fault)
        for name, idx in (
            ("flow_saturation", K.S_FSAT),
            ("tyre_lift_off", K.S_FLIFT),
            ("cavitation", K.S_FCAV),
            ("end_stop", K.S_FEND),
        ):
            if sm[idx] > 0:
                active.add(name)
        for name in FAULTS:
            if name in active and name not in self._active:
                self.fault_log.append(FaultEvent(t0, name))
        self._active = active
        self.fault = next((name for name in FAULTS if name in active), None)
        self._stroke_fault = None
        self._faults_pending = bool(active)

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        """Set the position-loop target of the pad actuators [m] (None: unchanged).

        Targets beyond ``simulator.actuator_stroke`` are clipped (fault ``stroke_limit``).

        Raises
        ------
        ValueError
            For a non-finite target, or a non-zero right target when the right pad is not driven.
        """
        if left is not None:  # (the servo node's path, once per ACT_CMD: kept short)
            value = float(left)
            stroke = self._stroke
            if not -stroke <= value <= stroke:  # beyond the stroke, or NaN
                value = self._clip_target("left", value)
            self._par[_P_TGT_L] = value
            self._hdr[_H_SETPOINT] = value + self._offset_setpoint
        if right is not None:
            value = self._clip_target("right", right)
            if value != 0.0 and not self.config.right_pad_driven:
                raise ValueError(f"right={value!r}: the right pad is fixed (set simulator.right_pad_driven = true)")
            self._par[K.P_TGT_R] = value

    def _clip_target(self, name: str, value: float) -> float:
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{name}={value!r} must be finite")
        stroke = self._stroke
        if value > stroke or value < -stroke:
            value = math.copysign(stroke, value)
            self._stroke_fault = "stroke_limit"
            self._faults_pending = True
        return value

    def set_actuator_enabled(self, enabled: bool) -> None:
        """Enable the position loop; disabled closes the servo valve (pads held hydraulically)."""
        self._par[K.P_ENABLED] = 1.0 if enabled else 0.0

    @property
    def actuator_enabled(self) -> bool:
        """Whether the position loop is enabled."""
        return bool(self._par[K.P_ENABLED] > 0.5)

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None:
        """A rectangular force pulse on the sprung mass, starting now.

        Parameters
        ----------
        force_n : float
            Vertical force [N], + up.
        duration_s : float
            Pulse length [s] (> 0).
        roll_arm_m : float
            Lateral point of application [m], + towards the left strut (so a positive force with a
            positive arm rolls the body left side up).
        """
        if not (math.isfinite(force_n) and duration_s > 0 and math.isfinite(roll_arm_m)):
            raise ValueError(f"{force_n=}, {duration_s=}, {roll_arm_m=}: need finite values, duration > 0")
        self._par[K.P_FEXT] = force_n
        self._par[K.P_ARM] = roll_arm_m
        self._par[K.P_TON] = self.t - 0.5 * self._dt
        self._par[K.P_TOFF] = self.t + duration_s - 0.5 * self._dt

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None:
        """Put the body at an offset (wheels and fluid in held static equilibrium), then release.

        The held equilibrium is solved statically with the full nonlinear gas law and chamber
        volumes (seal friction ignored); all velocities and line flows start at zero.
        """
        if not (math.isfinite(offset_bounce_m) and math.isfinite(offset_roll_rad)):
            raise ValueError(f"{offset_bounce_m=} and {offset_roll_rad=} must be finite")
        self._set_held_equilibrium(offset_bounce_m, offset_roll_rad)

    # ------------------------------------------------------------------ sensors
    def _refill_noise(self) -> None:
        """Draw the next block of scaled noise plus offsets (blocks keep it deterministic per seed)."""
        block = self._rng.standard_normal((K.NOISE_ROWS, K.N_CH))
        np.multiply(block, self._sigma, out=self._noise)
        np.add(self._noise, self._offset, out=self._noise)
        self._hdr[K.H_NOISE_POS] = 0

    def read_sensors(self) -> dict[str, float]:
        """Every canonical sensor signal (docs/contract.md §2) at :attr:`t`, with the sensor model.

        SI units, gauge pressures, oil temperature in °C; includes ``actuator_position`` (servo
        feedback) and ``actuator_setpoint`` (the current target, noise-free).  The load cell
        (``actuator_force``) reads the total force under the pad: static wheel load, pad weight,
        dynamic tyre force and pad inertia.
        """
        return dict(zip(SENSOR_SIGNALS, self.read_sensor_values(), strict=True))

    def read_sensor_values(self) -> list[float]:
        """The values of :meth:`read_sensors` as a list in :data:`SENSOR_SIGNALS` order (faster)."""
        values = self._values
        if _run_read(0, 0, self._st, values) < 0:
            self._run_read_refilled(0, 0, values)
        return values.tolist()  # type: ignore[no-any-return]

    def read_sensor_array(self, out: np.ndarray) -> None:
        """Write the values of :meth:`read_sensor_values` into ``out`` (the same numbers, without a list).

        ``out``: a writable C-contiguous float64 array of shape ``(len(SENSOR_SIGNALS),)``
        (else ValueError).
        """
        if out is not self._checked_out:
            self._check_out(out)
        if _run_read(0, 0, self._st, out) < 0:
            self._run_read_refilled(0, 0, out)

    def truth(self) -> dict[str, float]:
        """Noise-free physical state (same names as :meth:`read_sensors`, unfiltered, plus extras).

        Extras: ``bounce``, ``roll``, ``bounce_acc``, ``roll_acc``, ``bounce_vel``, ``roll_vel``,
        ``wheel_vel_left/right``, ``susp_defl_left/right`` (strut extension at the body), ``tyre_force_left/right``
        (dynamic), ``strut_force_left/right`` (dynamic HIS force), ``gas_pressure_a/b`` (absolute),
        ``gas_volume_a/b``, ``valve_flow_<port or accumulator_a/b>``, ``pad_velocity_left/right``,
        ``spool_left/right`` (normalised), ``dissipated_energy`` [J].
        """
        out = dict(zip(SENSOR_SIGNALS, self._out.tolist(), strict=True))
        out["actuator_setpoint"] = float(self._par[K.P_TGT_L])
        sm = self._sm.tolist()
        b1, b2 = self.rig.vehicle.half_track
        ys, th, y1, y2 = sm[K.S_Q : K.S_Q + 4]
        out.update(
            bounce=ys,
            roll=th,
            bounce_vel=sm[K.S_QD],
            roll_vel=sm[K.S_QD + 1],
            wheel_vel_left=sm[K.S_QD + 2],
            wheel_vel_right=sm[K.S_QD + 3],
            bounce_acc=sm[K.S_QDD],
            roll_acc=sm[K.S_QDD + 1],
            susp_defl_left=ys + b1 * th - y1,
            susp_defl_right=ys - b2 * th - y2,
            tyre_force_left=sm[K.S_FT],
            tyre_force_right=sm[K.S_FT + 1],
            strut_force_left=sm[K.S_FH],
            strut_force_right=sm[K.S_FH + 1],
            pad_velocity_left=sm[K.S_PADV],
            pad_velocity_right=sm[K.S_PADV + 1],
            spool_left=sm[K.S_SP],
            spool_right=sm[K.S_SP + 1],
            dissipated_energy=sm[K.S_WORK],
        )
        p, vg = self._p.tolist(), self._vg.tolist()
        for g, n, name in self._gas_index:
            out[f"gas_pressure_{name}"] = self.network.gas_pbar_abs + p[n]
            out[f"gas_volume_{name}"] = vg[g]
        out.update(zip(self._valve_keys, self._qv.tolist(), strict=True))
        return out

    # ------------------------------------------------------------------ statics
    def _set_held_equilibrium(self, ys: float, th: float) -> None:
        rig, net, par = self.rig, self.network, self._par
        v = rig.vehicle
        b = (v.half_track[0], -v.half_track[1])
        yb = np.array([ys + b[0] * th, ys + b[1] * th])
        pads = self._sm[K.S_PAD : K.S_PAD + 2].copy()
        rigid = rig.bushing.rigid
        n_circ = len(net.circuits)
        beta = rig.hydraulics.fluid.bulk_modulus
        gas_of = {
            int(net.node_circuit[n]): int(net.node_gas[n]) for n in range(net.node_c0.size) if net.node_gas[n] >= 0
        }
        c_oil = [
            float(net.node_c0[(net.node_circuit == c) & (net.node_gas < 0)].sum())
            + sum(net.port_v0[k] / beta for k in net.circuits[c])
            for c in range(n_circ)
        ]

        def unpack(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            yw = u[0:2]
            pc = u[2 : 2 + n_circ]
            zs = yb if rigid else u[2 + n_circ : 4 + n_circ]
            return yw, pc, zs

        def residual(u: np.ndarray) -> np.ndarray:
            yw, pc, zs = unpack(u)
            d = yb - yw
            ds = zs - yw
            pport = np.zeros(4)
            for c, (ka, kb) in enumerate(net.circuits):
                pport[ka] = pport[kb] = pc[c]
            fh = np.array(
                [
                    -(net.port_g[0] * pport[0] + net.port_g[1] * pport[1]),
                    -(net.port_g[2] * pport[2] + net.port_g[3] * pport[3]),
                ]
            )
            ks = np.array(v.spring_stiffness)
            kt = np.array(v.tyre_stiffness)
            ft = np.maximum(kt * (pads - yw), -np.array([par[K.P_T1], par[K.P_T2]]))
            r = [ks * d - fh + ft]  # wheel force balance (strut force on the wheel is -fh)
            rc = []
            for c, ports in enumerate(net.circuits):
                out_vol = sum(net.port_g[k] * ds[k // 2] for k in ports)
                if c in gas_of:
                    vbar = net.gas_vbar[gas_of[c]]
                    vgas = vbar - (out_vol - c_oil[c] * pc[c])
                    vgas = max(vgas, 1e-9)
                    rc.append((pc[c] - net.gas_pbar_abs * ((vbar / vgas) ** net.polytropic_index - 1.0)) / 1e5)
                else:
                    rc.append((c_oil[c] * pc[c] - out_vol) * 1e9)
            r.append(np.array(rc))
            if not rigid:
                r.append(rig.bushing.stiffness * (yb - zs) + fh)
            return np.concatenate(r)

        n_u = 2 + n_circ + (0 if rigid else 2)
        u0 = np.zeros(n_u)
        u0[0:2] = self._sm[K.S_Q + 2 : K.S_Q + 4]
        if not rigid:
            u0[2 + n_circ :] = yb
        sol = scipy.optimize.least_squares(
            residual,
            u0,
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            x_scale=np.concatenate([[1e-3, 1e-3], [1e5] * n_circ, [1e-3] * (0 if rigid else 2)]),
        )
        yw, pc, zs = unpack(sol.x)
        sm = self._sm
        sm[K.S_Q : K.S_Q + 4] = [ys, th, yw[0], yw[1]]
        sm[K.S_QD : K.S_QD + 4] = 0.0
        sm[K.S_QDD : K.S_QDD + 4] = 0.0
        sm[K.S_Z : K.S_Z + 2] = zs
        sm[K.S_ZD : K.S_ZD + 2] = 0.0
        sm[K.S_DS : K.S_DS + 2] = zs - yw
        for n in range(net.node_c0.size):
            c = int(net.node_circuit[n])
            self._p[n] = pc[c]
            g = int(net.node_gas[n])
            if g >= 0:
                vbar = net.gas_vbar[g]
                self._vg[g] = vbar * (1.0 + pc[c] / net.gas_pbar_abs) ** (-1.0 / net.polytropic_index)
                self._p[n] = net.gas_pbar_abs * ((vbar / self._vg[g]) ** net.polytropic_index - 1.0)
        self._ql[:] = 0.0
        self._w[:] = 0.0
        self._qv[:] = 0.0
        self._refresh_outputs()

    def _refresh_outputs(self) -> None:
        """Recompute the truth channels from the state (after a state change outside the kernel)."""
        sm, out, par = self._sm, self._out, self._par
        b1, b2 = self.rig.vehicle.half_track
        ys, th, y1, y2 = sm[K.S_Q : K.S_Q + 4]
        kt = self.rig.vehicle.tyre_stiffness
        sm[K.S_FT] = kt[0] * (sm[K.S_PAD] - y1)
        sm[K.S_FT + 1] = kt[1] * (sm[K.S_PAD + 1] - y2)
        out[0], out[1] = sm[K.S_PAD], sm[K.S_PAD + 1]
        out[2] = par[K.P_T1] + sm[K.S_FT] + par[K.P_MPAD] * (GRAVITY + sm[K.S_PADA])
        out[3], out[4] = ys + b1 * th, ys - b2 * th
        out[5] = sm[K.S_QDD] + b1 * sm[K.S_QDD + 1]
        out[6] = sm[K.S_QDD] - b2 * sm[K.S_QDD + 1]
        out[7], out[8] = y1, y2
        for k in range(4):
            node = int(self.network.port_node[k])
            out[9 + k] = par[K.P_PBAR] + self._p[node] if node >= 0 else 0.0
        out[13] = sm[K.S_TEMP]
        out[14] = par[K.P_TGT_L]
        out[15] = sm[K.S_PAD]
        self._filt[:, 0] = out
        self._filt[:, 1] = 0.0
