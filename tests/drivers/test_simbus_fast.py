"""Regression tests of the simulated bus's fast paths: frames and timestamps stay bit-identical.

The golden digests below were recorded from the event-per-frame implementation of
``hisrig/drivers/simbus.py`` at commit 351b957 (before the fast paths existed), on a deterministic
toy signal source so that they do not depend on the physics (which is developed separately).  Each
digest is a sha256 over every received frame (``repr`` of the timestamp, id, flags, data) plus the
bus's counters, for a consumer that reads ~0.3 s of frames and sends ACT_CMD every 2 ms.

``test_fast_equals_general_path_*`` compare the tick-batched fast path with the general
event-per-frame path in the same run (also on the real simulator, whose numbers may change).
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

import can
import numpy as np
import pytest

from hisrig.drivers.bus_timing import classic_frame_bits, frame_bits
from hisrig.drivers.simbus import SimulatedRigBus

_SIGNALS = (
    "road_left", "road_right", "actuator_force", "body_disp_left", "body_disp_right",
    "body_acc_left", "body_acc_right", "wheel_disp_left", "wheel_disp_right",
    "pressure_left_top", "pressure_left_bottom", "pressure_right_top", "pressure_right_bottom",
    "oil_temperature",
)  # fmt: skip


class _Toy:
    """Deterministic stand-in for the rig simulator (sines, seeded noise, a first-order pad)."""

    def __init__(self, seed: int) -> None:
        self.t = 0.0
        self._rng = np.random.default_rng(seed)
        self.target = 0.0
        self.position = 0.0
        self.enabled = False

    def advance(self, t_end: float) -> None:
        if self.enabled:
            self.position = self.target + (self.position - self.target) * math.exp(-(t_end - self.t) / 0.005)
        self.t = t_end

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        if left is not None:
            self.target = left

    def set_actuator_enabled(self, enabled: bool) -> None:
        self.enabled = enabled

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None:
        pass

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None:
        pass

    def read_sensors(self) -> dict[str, float]:
        noise = self._rng.normal(0.0, 1.0, len(_SIGNALS))
        w = 2 * math.pi * 3.0 * self.t
        out = {name: 0.05 * float(noise[i]) for i, name in enumerate(_SIGNALS)}  # saturating, negative
        out["road_left"] = self.position + 2e-6 * noise[0]
        out["actuator_force"] = 100.0 * math.sin(w) + 2.0 * noise[2]
        out["body_disp_left"] = 1e-3 * math.sin(w) + 2e-6 * noise[3]
        out["body_acc_left"] = -((2 * math.pi * 3.0) ** 2) * 1e-3 * math.sin(w) + 0.01 * noise[5]
        for i, name in enumerate(_SIGNALS[9:13]):
            out[name] = 20e5 + 1e4 * math.sin(w + i) + 500.0 * noise[9 + i]
        out["oil_temperature"] = 25.0 + 0.02 * noise[13]
        out["actuator_position"] = self.position
        return out


FAULTS = "drop=0.02,drop:0x101=0.3,error=0.01,silent=0x102@0.05-0.08,silent=daq@0.12-0.125,busoff=0.2-0.21"

SCENARIOS: dict[str, dict[str, Any]] = {
    "plain": {},
    "faults": {"faults": FAULTS},
    "tiny_queues": {"tx_queue_size": 2, "rx_queue_size": 40, "bitrate": 250_000},
    "own_filters": {"receive_own_messages": True, "can_filters": [{"can_id": 0x100, "can_mask": 0x7F8}]},
    "worst_rate": {"stuffing": "worst", "sensor_rate_hz": 700.0, "start_time": 1.7e9},
}


def _run(bus: SimulatedRigBus, seconds: float = 0.3) -> str:
    """Consume ``seconds`` of frames (ACT_CMD every 2 ms, some bursts); digest of what was seen."""
    h = hashlib.sha256()
    cmd = bus.dbc.database.get_message_by_name("ACT_CMD")
    next_cmd = 0.0
    alive = 0
    n = 0
    t0 = bus._start_time
    while True:
        msg = bus.recv(timeout=0.05)
        if msg is None:
            h.update(b"none")
            bus.advance(0.003)
            if bus.sim_time >= seconds:
                break
            continue
        n += 1
        h.update(
            repr(
                (msg.timestamp, msg.arbitration_id, msg.is_extended_id, msg.is_error_frame, msg.is_rx,
                 msg.is_remote_frame, msg.dlc, bytes(msg.data), msg.channel)
            ).encode()
        )  # fmt: skip
        t = msg.timestamp - t0
        if t >= seconds:
            break
        if t >= next_cmd:
            setpoint = 0.004 * math.sin(2 * math.pi * 5 * t)
            data = cmd.encode({"actuator_setpoint": setpoint, "enable": int(t > 0.02), "alive_counter": alive})
            try:
                bus.send(can.Message(arbitration_id=0x50, data=data, is_extended_id=False))
                if n % 37 == 0:  # a burst of host frames of various ids (arbitration against the DAQ)
                    for k in range(3):
                        bus.send(can.Message(arbitration_id=0x0F0 + 0x80 * k, data=bytes([k, n & 0xFF, 0x55])))
                    bus.send(can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x00" * 8))
            except can.CanOperationError:
                h.update(b"tx-error")
            alive = (alive + 1) & 0xFF
            next_cmd += 0.002
        if n % 500 == 0:  # let the receive queue fill up (overflow with a small rx queue)
            bus.advance(0.02)
    stats = bus.stats
    h.update(json.dumps(stats, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _run_mixed(bus: SimulatedRigBus, seconds: float = 0.2) -> str:
    """A consumer that pokes at the bus between frames: odd timeouts, advance() by odd spans,
    flush_tx_buffer(), filters switched on and off, stats and sim_time reads, remote frames."""
    h = hashlib.sha256()
    n = 0
    timeouts = (None, 0.0, 1.3e-4, 0.05, 7e-4)
    while bus.sim_time < seconds:
        n += 1
        msg = bus.recv(timeout=timeouts[n % len(timeouts)])
        if msg is not None:
            h.update(
                repr(
                    (
                        msg.timestamp,
                        msg.arbitration_id,
                        msg.is_error_frame,
                        msg.is_remote_frame,
                        msg.dlc,
                        bytes(msg.data),
                    )
                ).encode()
            )
        else:
            h.update(b"none")
        try:
            if n % 7 == 0:
                bus.send(can.Message(arbitration_id=0x050 + (n % 3) * 0x100, data=bytes([n & 0xFF] * (n % 9))))
            if n % 41 == 0:
                bus.send(can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=3))
        except can.CanOperationError:
            h.update(b"tx-error")
        if n % 53 == 0:
            bus.flush_tx_buffer()
        if n % 97 == 0:
            bus.advance(1.37e-4 * (n % 5))
        if n % 300 == 0:
            bus.set_filters([{"can_id": 0x101, "can_mask": 0x7FF}] if (n // 300) % 2 else None)
        if n % 111 == 0:
            h.update(json.dumps(bus.stats, sort_keys=True, default=str).encode())
            h.update(repr(bus.sim_time).encode())
    h.update(json.dumps(bus.stats, sort_keys=True, default=str).encode())
    return h.hexdigest()


def digest_mixed(scenario: str, seed: int) -> str:
    with SimulatedRigBus("rig0", simulator=_Toy(seed), seed=seed, **SCENARIOS[scenario]) as bus:
        return _run_mixed(bus)


def digest(scenario: str, seed: int, **extra: Any) -> str:
    kwargs = {**SCENARIOS[scenario], **extra}
    with SimulatedRigBus("rig0", simulator=_Toy(seed), seed=seed, **kwargs) as bus:
        return _run(bus)


GOLDEN: dict[tuple[str, int], str] = {  # recorded at commit 351b957 (event-per-frame implementation)
    ("plain", 0): "799fe37f5360161fb7cdf4205fa4be6cce75e0a01e99dad4c6be53f2ce3527ad",
    ("plain", 1): "f818694fd174c949386526ee0bd2f3117cf0c1830cf22ac342f1e86f73cab1a8",
    ("faults", 0): "098851d71359f4c194d861f3593d23e233b4bec820ad5cc28db859fd42945b67",
    ("faults", 1): "63ed1204f236d1ea03aca094c3f17d2d98ed334fcb069f24451f80e090e036c8",
    ("tiny_queues", 0): "2a9ad280133c57498b70f0eb6bc3a5781228057701d1793b9d26cf95b8f8a5f3",
    ("tiny_queues", 1): "005bf29a1d4b3b61e12be1f8cdef57795ab6e9b7d98bc7ee330d0ffb8e2b702e",
    ("own_filters", 0): "a4034a617c598d6f5a0193956e5855b292c8e3e0bffdcc92f95f003dfc8d65bb",
    ("own_filters", 1): "d8cdf06cb47c7ea51ed584ec52fb2095a033d5e362438e626a67f3ac88228405",
    ("worst_rate", 0): "b5d7cdd42b6c88264d09e172710777e733c47f90828a163efe40a1864d81914b",
    ("worst_rate", 1): "cdb87b6e7c313c2da67b1d966b9e5ae25a906d43239fa83441560eff7f3b67e5",
}


@pytest.mark.parametrize(("scenario", "seed"), sorted(GOLDEN))
def test_golden_digest(scenario: str, seed: int) -> None:
    assert digest(scenario, seed) == GOLDEN[scenario, seed]


GOLDEN_MIXED: dict[tuple[str, int], str] = {  # recorded at commit 351b957 with _run_mixed
    ("plain", 0): "592b8240a3ee103ce0f19c8bea99b07c2356f405eb619bf8c15f67d83f185119",
    ("faults", 0): "06a6db9cb7f18680f235d684fe71add42aa1709350ff2a71d613d6df66091a45",
    ("tiny_queues", 0): "f45daf0aafc0a91fc1d2fd169005b0bff09add9c02cbb04e9ff7f9d8a08985b9",
    ("own_filters", 0): "c2a8c39785f8b5b01a74df745616711f55ba4ad8db16178667774e920a19a625",
    ("worst_rate", 0): "490c1e72b977669c51120e098342660aba4e650fc0fcfc2de4736dd151e9bb0a",
}


@pytest.mark.parametrize(("scenario", "seed"), sorted(GOLDEN_MIXED))
def test_golden_digest_mixed_calls(scenario: str, seed: int) -> None:
    assert digest_mixed(scenario, seed) == GOLDEN_MIXED[scenario, seed]


@pytest.mark.parametrize("scenario", ["plain", "faults", "own_filters"])
def test_fast_equals_general_path_real_simulator(scenario: str) -> None:
    """Same frames, timestamps and counters with and without the fast paths, on the real physics."""
    pytest.importorskip("hisrig.sim")
    digests = []
    for fast_paths in (True, False):
        with SimulatedRigBus("rig0", seed=1, fast_paths=fast_paths, **SCENARIOS[scenario]) as bus:
            assert (bus._kernel is not None) == fast_paths
            digests.append(_run(bus, 0.15))
    assert digests[0] == digests[1]


def test_fused_advance_and_read_equals_the_two_calls() -> None:
    """The DAQ tick's one-call sample (``RigSimulator.advance_and_read``) gives the frames of
    ``advance`` + ``read_sensor_array``, bit for bit, with the servo following a sine."""
    pytest.importorskip("hisrig.sim")
    digests = []
    for fused in (True, False):
        with SimulatedRigBus("rig0", seed=3) as bus:
            assert bus._sim_advance_read is not None
            if not fused:
                bus._sim_advance_read = None
            digests.append(_run(bus, 0.15))
    assert digests[0] == digests[1]


@pytest.mark.parametrize("scenario", ["plain", "tiny_queues", "worst_rate"])
def test_fast_equals_general_path_toy(scenario: str) -> None:
    digests = []
    for fast_paths in (True, False):
        with SimulatedRigBus("rig0", simulator=_Toy(2), seed=2, fast_paths=fast_paths, **SCENARIOS[scenario]) as bus:
            digests.append(_run(bus, 0.1))
    assert digests[0] == digests[1]


def test_exact_stuffing_matches_the_reference_bit_sequence() -> None:
    """classic_frame_bits (table/kernel driven) equals a bit-by-bit reference of the ISO rule."""
    rng = np.random.default_rng(3)

    def reference(fid: int, data: bytes, ext: bool) -> int:
        if ext:
            bits = [0, *_bits(fid >> 18, 11), 1, 1, *_bits(fid & 0x3FFFF, 18), 0, 0, 0, *_bits(len(data), 4)]
        else:
            bits = [0, *_bits(fid, 11), 0, 0, 0, *_bits(len(data), 4)]
        for b in data:
            bits += _bits(b, 8)
        crc = 0
        for b in bits:
            fb = b ^ ((crc >> 14) & 1)
            crc = (crc << 1) & 0x7FFF
            if fb:
                crc ^= 0x4599
        bits += _bits(crc, 15)
        stuff, run, last = 0, 0, -1
        for b in bits:
            if b == last:
                run += 1
            else:
                last, run = b, 1
            if run == 5:
                stuff += 1
                last, run = 1 - b, 1
        return len(bits) + stuff + 13

    for _ in range(3000):
        ext = bool(rng.integers(2))
        fid = int(rng.integers(1 << 29)) if ext else int(rng.integers(1 << 11))
        n = int(rng.integers(9))
        kind = rng.integers(3)
        if kind == 0:
            data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        else:  # long equal runs
            data = bytes([0xFF if kind == 1 else 0x00] * n)
        expected = reference(fid, data, ext)
        assert classic_frame_bits(fid, data, ext) == expected, (fid, data, ext)
        assert frame_bits(fid, data, is_extended_id=ext).total == expected


def _bits(value: int, n: int) -> list[int]:
    return [(value >> i) & 1 for i in range(n - 1, -1, -1)]


def test_read_sensor_values_is_the_vector_form_of_read_sensors() -> None:
    """The bus samples RigSimulator through read_sensor_values(): it must equal read_sensors()."""
    sim_mod = pytest.importorskip("hisrig.sim")
    from hisrig.model.params import load_rig

    rig = load_rig("uts-half-car")
    a, b = sim_mod.RigSimulator(rig, seed=4), sim_mod.RigSimulator(rig, seed=4)
    for t in (1e-3, 2e-3, 0.0105):
        a.advance(t)
        b.advance(t)
        assert a.read_sensors() == dict(zip(sim_mod.SENSOR_SIGNALS, b.read_sensor_values(), strict=True))


def test_kernel_encoding_equals_the_python_encoders() -> None:
    """The numba DAQ kernel gives the payloads and bit counts of the Python codecs, rounding ties,
    NaN, saturation and negative values included."""
    rng = np.random.default_rng(11)
    for stuffing in ("exact", "worst", "none"):
        bus = SimulatedRigBus("rig0", simulator=_Toy(0), stuffing=stuffing)
        try:
            assert bus._kernel is not None
            kernel, names, tables = bus._kernel
            for trial in range(400):
                values = {}
                for p in bus._periodic:
                    for sig in p.codec.layout.signals:
                        name, scale, offset = sig.name, sig.scale, sig.offset
                        lo, hi = sig.raw_bounds
                        kind = trial % 5
                        if kind == 0:  # exact rounding ties
                            v = (int(rng.integers(lo, hi + 1)) + 0.5) * scale + offset
                        elif kind == 1:
                            v = float(rng.normal(0.0, 1.0)) * (hi - lo) * scale  # saturates
                        elif kind == 2:
                            v = float("nan") if rng.random() < 0.5 else -0.0
                        else:
                            v = float(rng.uniform(lo, hi)) * scale + offset
                        values[name] = v
                alive_before = tables[3].copy()
                vals = np.array([values.get(k, 0.0) for k in names], dtype=np.float64)
                n = kernel(vals, trial, *tables)
                rows = tables[-1][:n].tolist()
                assert [r[0] for r in rows] == [i for i, p in enumerate(bus._periodic) if trial % p.every == 0]
                for f, word, bits in rows:
                    codec = bus._periodic[f].codec
                    data = codec.encode(values, (int(alive_before[f]) + 1) & 0xFF)
                    assert word.to_bytes(codec.layout.length, "little") == data
                    assert bits == classic_frame_bits(codec.layout.frame_id, data, codec.layout.extended, stuffing)
            vals[0] = float("inf")
            assert kernel(vals, 0, *tables) == -1
        finally:
            bus.shutdown()


def test_packed_kernel_equals_the_kernel() -> None:
    """daq_tick_packed (four arguments) encodes exactly as daq_tick on the same tables, and both
    share the alive counters and the sample vector the simulator writes."""
    pytest.importorskip("hisrig.sim")
    from hisrig.drivers import _wire_kernel as wk

    rng = np.random.default_rng(5)
    with SimulatedRigBus("rig0", seed=0) as bus:
        assert bus._kernel is not None and bus._kernel_packed is not None
        kernel, _names, tables = bus._kernel
        packed, fbuf, ibuf, out = bus._kernel_packed
        assert np.shares_memory(bus._values, fbuf) and np.shares_memory(bus._daq_alive, ibuf)
        for trial in range(300):
            bus._values[:] = rng.normal(0.0, 1e-3, len(bus._values))
            alive = bus._daq_alive.copy()
            n = packed(fbuf, trial, ibuf, out)
            rows = out[:n].tolist()
            bus._daq_alive[:] = alive
            assert kernel(bus._values, trial, *tables) == n
            assert tables[-1][:n].tolist() == rows
        assert wk.daq_tick_packed is packed


def test_frame_time_equals_classic_frame_bits() -> None:
    from hisrig.drivers.simbus.engine import _Frame

    rng = np.random.default_rng(5)
    bus = SimulatedRigBus("rig0", simulator=_Toy(0), bitrate=500_000)
    try:
        for _ in range(2000):
            ext = bool(rng.integers(2))
            fid = int(rng.integers(1 << 29)) if ext else int(rng.integers(1 << 11))
            data = bytes(rng.integers(0, 256, int(rng.integers(9)), dtype=np.uint8))
            if rng.random() < 0.3:
                data = bytes([0xFF * int(rng.integers(2))] * len(data))
            frame = _Frame(fid, data, ext, bus._host, 0)
            assert bus._frame_ns(frame) == frame.dur == classic_frame_bits(fid, data, ext) * 2000
    finally:
        bus.shutdown()
