"""The crane's CANopen network as data: the EDS files of its nodes and the PDO map (network.toml).
The code that reads them and opens the bus is the `canbus` package."""
from pathlib import Path

MAP_DIR = Path(__file__).resolve().parent
