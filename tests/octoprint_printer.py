"""OctoPrint's bundled virtual printer (`octoprint.plugins.virtual_printer`), an independent
Marlin simulator, served on a pseudo-terminal: prints the device's path on its first line of
stdout, then serves until its stdin closes.

    python tests/octoprint_printer.py '{"simulated_errors": ["100:resend"]}'

The one argument (JSON) overrides the plugin's own settings defaults. Run by
tests/test_printer_pty.py in an interpreter that has OctoPrint (pip install -e '.[printer-test]',
or the one DIWBENCH_OCTOPRINT_PYTHON names). The plugin is used as OctoPrint ships it; only
what its host (an OctoPrint server) would hand it is stood in for here: its settings, a data
folder, and the plugin manager it asks for hooks.
"""

from __future__ import annotations

import json
import sys
import tempfile
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # diwbench.printer.virtual_port


class PluginSettings:
    """The part of OctoPrint's plugin settings API the virtual printer reads."""

    def __init__(self, values: dict, folder: str):
        self.values, self.folder = values, folder

    def get(self, path, merged=False):
        value = self.values
        for key in path:
            value = value.get(key) if isinstance(value, dict) else None
        return value

    def get_int(self, path):
        return int(self.get(path))

    def get_float(self, path):
        return float(self.get(path))

    def get_boolean(self, path):
        return bool(self.get(path))

    def global_get_basefolder(self, name):
        return self.folder


def main() -> int:
    from octoprint.plugins.virtual_printer import VirtualPrinterPlugin, virtual

    from diwbench.printer.virtual_port import VirtualPort

    values = VirtualPrinterPlugin().get_settings_defaults()
    values.update(json.loads(sys.argv[1]) if len(sys.argv) > 1 else {})
    virtual.plugin_manager = lambda: types.SimpleNamespace(get_hooks=lambda name: {})
    with tempfile.TemporaryDirectory() as folder:
        printer = virtual.VirtualPrinter(PluginSettings(values, folder), None, folder, read_timeout=0.05)
        with VirtualPort(printer, serialize=False) as port:
            print(port.path, flush=True)
            sys.stdin.read()  # until the test closes our stdin (or ends)
        printer.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
