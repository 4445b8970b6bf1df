"""A minimal service for runtime tests: every cycle command comes back as a cycle event."""
from dataclasses import dataclass

from runtime import MalformedMessage, Service
from schemas import codec


@dataclass(frozen=True)
class Settings:
    prefix: str = "echo"


def main(argv=None):
    svc = Service("echo", Settings, argv)
    out = svc.publisher("cycle_events")
    Event = codec.msgtype("loader_msgs/msg/CycleEvent")

    def on_command(msg):
        if msg.command == "":
            raise MalformedMessage("empty command")
        out.put(Event(header=codec.header(svc.clock.now()), cycle=msg.cycle, from_state="",
                      to_state=f"{svc.settings.prefix}:{msg.command}", kind="transition",
                      reason="", attempt=0))

    svc.subscribe("cycle_command", on_command)
    svc.run()


if __name__ == "__main__":
    main()
