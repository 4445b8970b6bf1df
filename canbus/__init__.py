"""The crane's CAN bus, shared by the CAN bridge and the simulated devices: the CANopen network map
(schemas/canopen: EDS files and network.toml) read and checked, and the bus opened from config."""
from .bus import CanBusSettings, OwnFrameFilter, bus_settings, open_bus, open_network
from .network import (
    GRAPPLE_CLOSE, GRAPPLE_HOLD, GRAPPLE_OPEN, CraneNetwork, EncoderChannel, NetworkMapError,
    PlcNode, SetpointRangeError, load_network, parse_network,
)

__all__ = [
    "CanBusSettings", "OwnFrameFilter", "bus_settings", "open_bus", "open_network",
    "GRAPPLE_CLOSE", "GRAPPLE_HOLD", "GRAPPLE_OPEN", "CraneNetwork", "EncoderChannel",
    "NetworkMapError", "PlcNode", "SetpointRangeError", "load_network", "parse_network",
]
