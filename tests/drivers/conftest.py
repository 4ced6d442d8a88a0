"""Shared fixtures of the driver tests.

``bus_pair`` -- the bus contract fixture, parametrized over ``"virtual"`` (python-can's virtual
interface with a second virtual bus as the far node) and ``"hisrig_sim"`` (the simulated rig as
the far node).  It yields a :class:`BusPair`:

* ``pair.bus`` -- the bus under test (hisrig's side);
* ``pair.emit(n)`` -- make the far node send ``n`` frames (a no-op for the simulated rig, which
  streams its sensor frames anyway);
* ``pair.far_ids`` -- the identifiers the far node sends;
* ``pair.far_received()`` -- the frames (id, data) the far node received from ``pair.bus``;
* ``pair.open()`` -- a fresh bus of the same kind (for context-manager and shutdown tests).

``ToySource`` -- a tiny deterministic stand-in for :class:`hisrig.sim.RigSimulator` (sines plus
seeded noise, a first-order pad that follows its target) for tests of the bus mechanics that must
not depend on the physics.  Fixtures: ``make_toy_bus(**kwargs)`` builds a ``SimulatedRigBus`` on
it (shut down after the test), ``toy_source`` is the class (test modules cannot import conftest
under ``--import-mode=importlib``).

Before the first test, :func:`pytest_collection_finish` warms numba's kernels of the simulated
bus and the simulator, so that no test's wall-clock window pays the one-time JIT compilation.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

SIGNALS = (
    "road_left", "road_right", "actuator_force", "body_disp_left", "body_disp_right",
    "body_acc_left", "body_acc_right", "wheel_disp_left", "wheel_disp_right",
    "pressure_left_top", "pressure_left_bottom", "pressure_right_top", "pressure_right_bottom",
    "oil_temperature",
)  # fmt: skip


class ToySource:
    """Deterministic signal source with the RigSimulator interface (no physics)."""

    def __init__(self, seed: int = 0, tau_s: float = 0.005) -> None:
        self.t = 0.0
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self.tau_s = tau_s
        self.target = 0.0
        self.position = 0.0
        self.enabled = False
        self.targets: list[tuple[float, float]] = []
        self.enables: list[tuple[float, bool]] = []
        self.forces: list[tuple[float, float, float]] = []
        self.releases: list[tuple[float, float, float]] = []

    def advance(self, t_end: float) -> None:
        if t_end < self.t:
            raise ValueError(f"{t_end=} before t={self.t}")
        if self.enabled:
            self.position = self.target + (self.position - self.target) * math.exp(-(t_end - self.t) / self.tau_s)
        self.t = t_end

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        if left is not None:
            self.target = left
            self.targets.append((self.t, left))

    def set_actuator_enabled(self, enabled: bool) -> None:
        self.enabled = enabled
        self.enables.append((self.t, enabled))

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None:
        self.forces.append((self.t, force_n, duration_s))

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None:
        self.releases.append((self.t, offset_bounce_m, offset_roll_rad))

    def read_sensors(self) -> dict[str, float]:
        noise = self._rng.normal(0.0, 1.0, len(SIGNALS))
        w = 2 * math.pi * 3.0 * self.t
        out = dict.fromkeys(SIGNALS, 0.0)
        out["road_left"] = self.position + 2e-6 * noise[0]
        out["actuator_force"] = 100.0 * math.sin(w) + 2.0 * noise[2]
        out["body_disp_left"] = 1e-3 * math.sin(w) + 2e-6 * noise[3]
        out["body_acc_left"] = -((2 * math.pi * 3.0) ** 2) * 1e-3 * math.sin(w) + 0.01 * noise[5]
        for i, name in enumerate(SIGNALS[9:13]):
            out[name] = 20e5 + 1e4 * math.sin(w + i) + 500.0 * noise[9 + i]
        out["oil_temperature"] = 25.0 + 0.02 * noise[13]
        out["actuator_position"] = self.position
        return out

    def truth(self) -> dict[str, float]:
        return {"actuator_position": self.position, "t": self.t}


def toy_bus(seed: int = 0, **kwargs: Any) -> Any:
    """A ``SimulatedRigBus`` on a :class:`ToySource` (virtual time unless ``realtime`` is given)."""
    from hisrig.drivers.simbus import SimulatedRigBus

    return SimulatedRigBus("rig0", simulator=ToySource(seed), seed=seed, **kwargs)


@pytest.fixture
def toy_source() -> type[ToySource]:
    """The :class:`ToySource` class (tests cannot import conftest under importlib mode)."""
    return ToySource


@pytest.fixture
def make_toy_bus() -> Iterator[Callable[..., Any]]:
    """Factory of toy buses that are shut down after the test."""
    buses: list[Any] = []

    def _make(**kwargs: Any) -> Any:
        bus = toy_bus(**kwargs)
        buses.append(bus)
        return bus

    yield _make
    for bus in buses:
        bus.shutdown()


_PURE_MODULES = frozenset({"test_actuator_limiter.py", "test_codec.py"})


def pytest_collection_finish(session: pytest.Session) -> None:
    """Compile (or load from numba's cache) the simulated bus's and the simulator's kernels once.

    The first frame of a simulated rig in a process pays numba's JIT: about 24 s on a cold cache
    and a loaded 2-core machine.  Paid inside a test, it lands in some wall-clock window (a
    commander's start-up timeout, a paced bus that must keep up) and fails whichever test happens
    to run first.  Paid here, before the first test and outside every per-test timeout, it
    changes nothing that a test checks.  Skipped when only pure tests of this directory run.
    """
    here = Path(__file__).parent
    if not any(
        Path(str(item.path)).parent == here and Path(str(item.path)).name not in _PURE_MODULES for item in session.items
    ):
        return
    warm = toy_bus()
    try:
        for _ in range(50):
            warm.recv(0.01)
    finally:
        warm.shutdown()
    if real_simulator_available():
        warm = can.Bus("rig0", interface="hisrig_sim", seed=0)
        try:
            for _ in range(50):
                warm.recv(0.01)
        finally:
            warm.shutdown()


def real_simulator_available() -> bool:
    try:
        from hisrig.sim import RigSimulator  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class BusPair:
    """The bus under test and its far node (module docstring)."""

    kind: str
    bus: can.BusABC
    emit: Callable[[int], None]
    far_ids: frozenset[int]
    far_received: Callable[[], list[tuple[int, bytes]]]
    open: Callable[[], can.BusABC]
    _cleanup: list[can.BusABC] = field(default_factory=list)


def _sim_kwargs() -> dict[str, Any]:
    if real_simulator_available():
        return {}
    return {"simulator": ToySource(0)}


@pytest.fixture(params=["virtual", "hisrig_sim"])
def bus_pair(request: pytest.FixtureRequest) -> Iterator[BusPair]:
    """A bus under test with its far node, on python-can ``virtual`` and on ``hisrig_sim``."""
    opened: list[can.BusABC] = []
    if request.param == "virtual":
        channel = f"contract-{uuid.uuid4().hex}"

        def _open() -> can.BusABC:
            b = can.Bus(channel, interface="virtual")
            opened.append(b)
            return b

        bus = _open()
        far = _open()
        counter = [0]

        def _emit(n: int) -> None:
            for _ in range(n):
                counter[0] += 1
                far.send(
                    can.Message(
                        arbitration_id=0x101,
                        data=bytes([counter[0] & 0xFF] * 7),
                        is_extended_id=False,
                    )
                )

        def _far_received() -> list[tuple[int, bytes]]:
            out = []
            while (m := far.recv(timeout=0.05)) is not None:
                out.append((m.arbitration_id, bytes(m.data)))
            return out

        pair = BusPair("virtual", bus, _emit, frozenset({0x101}), _far_received, _open)
    else:
        from hisrig.drivers.simbus import SimulatedRigBus

        def _open() -> can.BusABC:
            b = can.Bus("rig0", interface="hisrig_sim", seed=0, **_sim_kwargs())
            opened.append(b)
            return b

        bus = _open()
        assert isinstance(bus, SimulatedRigBus)

        def _far_received() -> list[tuple[int, bytes]]:
            bus.advance(0.01)  # let queued frames reach the wire
            return list(bus.host_frames_on_wire)

        ids = frozenset((*bus.sensor_ids, bus.status_id))
        pair = BusPair("hisrig_sim", bus, lambda n: None, ids, _far_received, _open)
    yield pair
    for b in opened:
        b.shutdown()
