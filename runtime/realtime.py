"""Real-time scheduling for the processes that stream to the crane (CAN bridge, devices, trajectory)."""
from __future__ import annotations

import os


def run_realtime(priority: int, thread_id: int | None = None) -> None:
    """SCHED_FIFO at `priority` for one thread, or for every thread of this process (threads started
    later inherit it). Raises PermissionError without CAP_SYS_NICE.

    A bus node's threads share the GIL: raising only the cycle thread would leave it waiting on a
    GIL holder that other work on the host preempted. Kernel RT throttling caps a runaway at 95 %.
    """
    for tid in [thread_id] if thread_id else map(int, os.listdir("/proc/self/task")):
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
