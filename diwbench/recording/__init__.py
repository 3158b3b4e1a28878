"""Print logs: one MCAP file per print, simulated or from a printer (docs/log_format.md).

`PrintLogWriter` writes one step at a time, survives a crash and never writes over a file;
`read_print_log` reads a log back into arrays, also one cut short; `recover.recover_mcap`
(`diwbench log --recover`) rebuilds a cut file with its index for other MCAP tools;
`simulated.SimulatedLog` logs a print in the simulator while it runs; `replay_log` prints a
log's commands again in the simulator and says where the two differ.
"""

from diwbench.recording.reader import PrintLog, PrintLogError, read_heightfields, read_print_log
from diwbench.recording.writer import LogExistsError, PrintLogWriter, default_log_path, view_to_uint8

__all__ = ["LogExistsError", "PrintLog", "PrintLogError", "PrintLogWriter", "default_log_path", "read_heightfields",
           "read_print_log", "view_to_uint8"]
