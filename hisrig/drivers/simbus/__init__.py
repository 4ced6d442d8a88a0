"""The simulated rig as a python-can bus: ``can.Bus(interface="hisrig_sim", channel="rig0", ...)``.

:class:`SimulatedRigBus` is a :class:`can.BusABC` (``send`` and ``_recv_internal``) whose far side
is the simulated rig (:class:`hisrig.sim.RigSimulator`) with its CAN nodes:

* the **DAQ node** samples ``sim.read_sensors()`` once per tick (``sensor_rate_hz``, default
  1 kHz) and queues the DBC's sensor frames (``RIG_*``; a frame whose DBC cycle time is longer than
  the fastest one keeps its own period), each with its own 8-bit ``alive_counter``;
* the **servo node** (:mod:`hisrig.drivers.servo`) receives ``ACT_CMD`` and publishes
  ``ACT_STATUS`` at its DBC cycle time (10 ms);
* the **host node** is hisrig: frames given to :meth:`SimulatedRigBus.send`.

Frames are encoded with the rig's DBC (:class:`hisrig.io.dbc.MessageCodec`); values outside a
signal's range saturate.

The wire (:mod:`hisrig.drivers.bus_timing`): one frame at a time, each taking its ISO 11898 bit
time at ``bitrate`` (``data_bitrate`` for a CAN FD data phase), stuff bits counted exactly by
default (``stuffing="worst"`` for the bound).  When the wire is free the pending frames of all
nodes arbitrate and the lowest identifier wins (a standard id beats an extended id with the same
base id).  A frame never starts before the previous one and its intermission end.  Every node has
a bounded transmit queue (``tx_queue_size``; when a rig node's queue is full the frame of lowest
priority, new or queued, is dropped); hisrig's receive queue is bounded
(``rx_queue_size``).  What does not fit is dropped and counted in :attr:`SimulatedRigBus.stats`
(a full host transmit queue makes ``send`` raise :class:`can.CanOperationError`, as a full
SocketCAN queue does).  A received frame's timestamp is the end of its EOF field, as simulated
time in seconds plus ``start_time``.

Time:

``realtime=False`` (default): **virtual time**.  The simulation advances only while the bus is
read: ``recv`` runs the simulation until the next frame reaches hisrig, so a consumer gets frames
as fast as it can take them, and ``send`` applies at the current simulated time.  Timeouts of
``recv`` are *simulated* seconds.  Same seed and same calls give bit-identical frames and
timestamps.
``realtime=True`` (or a speed factor ``realtime=10.0``): the simulation is paced to the wall clock
(times the factor, :mod:`~hisrig.drivers.simbus.pacing`); ``recv`` timeouts are wall-clock seconds.

Fault injection (``faults=``, a string or a mapping, see :func:`parse_faults`).

The modules, one concept each:

* :mod:`~hisrig.drivers.simbus.faults`: the fault script (:class:`FaultSpec`, :func:`parse_faults`);
* :mod:`~hisrig.drivers.simbus.engine`: the reference event engine (timed events, node queues,
  arbitration, the wire, the DAQ and servo nodes);
* :mod:`~hisrig.drivers.simbus.lanes`: the fused fast paths, bit-identical to the reference
  engine (``fast_paths=False`` switches them off);
* :mod:`~hisrig.drivers.simbus.rig`: the simulated rig as the bus samples and drives it;
* :mod:`~hisrig.drivers.simbus.pacing`: real-time pacing;
* :mod:`~hisrig.drivers.simbus.bus`: the python-can facade :class:`SimulatedRigBus`.

Entry point ``hisrig_sim`` (pyproject ``can.interface``).
"""

from hisrig.drivers.simbus.bus import SimulatedRigBus
from hisrig.drivers.simbus.faults import FaultSpec, parse_faults
from hisrig.drivers.simbus.rig import SignalSource

__all__ = ["FaultSpec", "SignalSource", "SimulatedRigBus", "parse_faults"]
