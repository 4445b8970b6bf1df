"""The crane's CANopen network: EDS files, the PDO map (network.toml) and the bus from config."""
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
