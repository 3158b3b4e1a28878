"""A firmware in this process behind a real serial device (a pseudo-terminal, POSIX), so that any
host program can open it as a printer: the driver through pyserial, Printrun, OctoPrint.

    with VirtualPort(FakeMarlin.from_url("fake://?corrupt_lines=3")) as port:
        driver = PrinterDriver.open(port.path)          # e.g. /dev/pts/7

    python -m diwbench.printer.virtual_port "fake://?boot_s=2"   # serve the stand-in; prints the path
    python -m diwbench.printer.virtual_port "sim://?task=Outline-Tiny-v0"   # the virtual printer

`firmware` is anything with pyserial's write(bytes) -> int / readline() -> bytes, as
`diwbench.printer.fake.FakeMarlin` (and OctoPrint's virtual printer) have. What the host
writes is handed to firmware.write (again with the rest, where it takes only part); what
firmware.readline returns is written back, one line a call (its newline added where the
firmware object leaves it off, as OctoPrint's does). `stall_after` cuts every reply that contains it
after those bytes and waits `stall_s` before the rest, as a USB adapter that splits a line.
`unplug()` closes the device under the host, as pulling the cable does. Calls into the
firmware are made one at a time unless `serialize=False` (a firmware with its own threads and
queues, whose readline blocks).
"""

from __future__ import annotations

import os
import select
import threading
import time


class _NoLock:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class VirtualPort:
    """`firmware` served on a new pseudo-terminal; `path` is the device the host opens."""

    def __init__(self, firmware, *, stall_after: bytes | None = None, stall_s: float = 0.15, serialize: bool = True):
        import tty

        self.firmware = firmware
        self.stall_after, self.stall_s = stall_after, float(stall_s)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # bytes as they are: no echo, no newline translation
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        # one call into the firmware at a time, unless it is thread-safe itself (serialize=False)
        self._lock = threading.Lock() if serialize else _NoLock()
        self._threads = [threading.Thread(target=self._to_firmware, name="virtual-port-in", daemon=True),
                         threading.Thread(target=self._to_host, name="virtual-port-out", daemon=True)]
        for t in self._threads:
            t.start()

    def _to_firmware(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                if not ready:
                    continue
                data = os.read(self._master, 4096)
            except (OSError, ValueError):
                return
            if not data:
                continue
            while data and not self._stop.is_set():
                with self._lock:
                    n = self.firmware.write(data)
                n = len(data) if n is None else int(n)
                data = data[n:]
                if data:
                    time.sleep(0.005)  # its input buffer is full: wait as a UART's flow control would

    def _to_host(self) -> None:
        while not self._stop.is_set():
            try:
                with self._lock:
                    line = self.firmware.readline()
            except Exception:  # noqa: BLE001 - a firmware that closed: the port goes quiet
                return
            if not line:
                time.sleep(0.005)
                continue
            if not line.endswith(b"\n"):
                line += b"\n"  # a firmware object whose readline gives one line a call, without its end
            pieces = [line]
            if self.stall_after and self.stall_after in line:
                cut = line.index(self.stall_after) + len(self.stall_after)
                pieces = [line[:cut], line[cut:]]
            try:
                for i, piece in enumerate(pieces):
                    if i:
                        time.sleep(self.stall_s)
                    if piece:
                        os.write(self._master, piece)
            except OSError:
                return

    def unplug(self) -> None:
        """The device goes away under the host (its reads and writes fail from now on)."""
        self._stop.set()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1

    def close(self) -> None:
        if self._master != -1:
            self.unplug()
        for t in self._threads:
            t.join(timeout=1.0)

    def __enter__(self) -> "VirtualPort":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    """Serve the stand-in firmware (a fake:// URL, default "fake://") or the virtual printer (a
    sim://?task=... URL) until Ctrl-C."""
    import sys

    from diwbench.printer.fake import FakeMarlin
    from diwbench.printer.simulated import SimulatedPrinter

    args = list(sys.argv[1:] if argv is None else argv)
    url = args[0] if args else "fake://"
    try:
        firmware = (SimulatedPrinter if url.startswith("sim://") else FakeMarlin).from_url(url)
    except ValueError as err:
        print(f"diwbench.printer.virtual_port: {err}", file=sys.stderr)
        return 2
    with VirtualPort(firmware) as port:
        print(port.path, flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            return 0


if __name__ == "__main__":
    raise SystemExit(main())
