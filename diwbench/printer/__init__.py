"""The hardware side: a serial G-code driver for a DIW printer, its settings, a stand-in
firmware for tests (`fake://`), and a print session that runs the env's steps on the printer
and logs them (`diwbench print`, docs/printer.md)."""

from diwbench.printer.driver import PrinterDriver, PrinterError, PrinterTimeout
from diwbench.printer.profile import PrinterProfile, load_profile

__all__ = ["PrinterDriver", "PrinterError", "PrinterTimeout", "PrinterProfile", "load_profile"]
