"""The grapple's command values, as loader_msgs/GrappleCommand.msg defines them (one definition)."""
from . import codec

_COMMAND = codec.msgtype("loader_msgs/msg/GrappleCommand")
OPEN: int = _COMMAND.OPEN
CLOSE: int = _COMMAND.CLOSE
HOLD: int = _COMMAND.HOLD
