"""Print logs: one MCAP file per print, simulated or from a printer (docs/log_format.md).

`PrintLogWriter` writes one step at a time and survives a crash; `read_print_log` reads a
log back into arrays, also one cut short; `record_simulated_print` logs a print of a task's
slice in the simulator; `replay_log` prints a log's commands again in the simulator and says
where the two differ.
"""

from diwbench.recording.reader import PrintLog, PrintLogError, read_print_log
from diwbench.recording.writer import PrintLogWriter, view_to_uint8

__all__ = ["PrintLog", "PrintLogError", "PrintLogWriter", "read_print_log", "view_to_uint8"]
