"""Where the device time of a compiled function goes: its kernels (XLA fusions, custom calls,
sorts, ...) from a `jax.profiler` trace, each named by the source line that produced it.

    prof = kernel_profile(compiled, lambda: compiled(*args), "prof/", calls=3)

Why our own: XProf / TensorBoard's profile plugin show the same trace interactively but are
not on the GPU machines we benchmark on and do not write a table a benchmark can keep in its
JSON. This reads the Chrome-trace file that `jax.profiler.trace` writes next to its XSpace
(`*.trace.json.gz`) and the compiled module's text (`compiled.as_text()`), whose instructions
carry `stack_frame_id`s into the module's StackFrames / FileLocations tables.

Device events are those of processes named "/device:..."; on a CPU backend, where XLA runs its
thunks on host threads, the host events whose names are instructions of the module are used.
Times are wall durations of the kernels (ms), summed over the profiled calls and divided by
`calls`; kernels on concurrent streams are counted in full.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import re
from typing import Any, Callable

_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(?:\([^=]*?\)|\S+)\s+([\w\-]+)\(.*?metadata=\{([^}]*)\}")
_CONTAINERS = {"while", "conditional", "call"}  # host events of these enclose their bodies' kernels
_META_OP = re.compile(r'op_name="([^"]*)"')
_META_FRAME = re.compile(r"stack_frame_id=(\d+)")
_META_FILE = re.compile(r'source_file="([^"]*)"\s+source_line=(\d+)')


def _table(text: str, name: str) -> dict[int, str]:
    """A numbered section of the module text (`FileNames`, `StackFrames`, ...): id -> rest of line."""
    out: dict[int, str] = {}
    m = re.search(rf"^{name}\n(.*?)(?:\n\n|\Z)", text, flags=re.S | re.M)
    if not m:
        return out
    for line in m.group(1).splitlines():
        head, _, rest = line.strip().partition(" ")
        if head.isdigit():
            out[int(head)] = rest.strip()
    return out


def source_locations(hlo_text: str) -> dict[str, dict[str, str]]:
    """Instruction name -> {"op": op_name, "opcode": ..., "source": "file:line function"} for
    every instruction of the module text that has metadata."""
    files = {k: v.strip('"') for k, v in _table(hlo_text, "FileNames").items()}
    funcs = {k: v.strip('"') for k, v in _table(hlo_text, "FunctionNames").items()}
    locs = {}
    for k, v in _table(hlo_text, "FileLocations").items():
        f = re.search(r"file_name_id=(\d+)", v)
        fn = re.search(r"function_name_id=(\d+)", v)
        ln = re.search(r"\bline=(\d+)", v)
        locs[k] = (files.get(int(f.group(1)), "?") if f else "?",
                   funcs.get(int(fn.group(1)), "?") if fn else "?", ln.group(1) if ln else "?")
    frames = {k: int(re.search(r"file_location_id=(\d+)", v).group(1))
              for k, v in _table(hlo_text, "StackFrames").items() if "file_location_id" in v}
    out: dict[str, dict[str, str]] = {}
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if not m:
            continue
        name, opcode, meta = m.group(1), m.group(2), m.group(3)
        op = _META_OP.search(meta)
        source = "?"
        fr = _META_FRAME.search(meta)
        sf = _META_FILE.search(meta)
        if fr and int(fr.group(1)) in frames and frames[int(fr.group(1))] in locs:
            file, func, ln = locs[frames[int(fr.group(1))]]
            source = f"{_short(file)}:{ln} {func}"
        elif sf:
            source = f"{_short(sf.group(1))}:{sf.group(2)}"
        out[name] = {"op": op.group(1) if op else "", "opcode": opcode, "source": source}
    return out


def _short(path: str) -> str:
    """A source path from its package folder on (diwbench/sim/pbf.py), or its base name."""
    parts = path.replace("\\", "/").split("/")
    for anchor in ("diwbench", "baselines", "tasks", "mujoco", "jax", "brax"):
        if anchor in parts:
            return "/".join(parts[parts.index(anchor):])
    return parts[-1]


def trace_events(log_dir: str) -> list[dict[str, Any]]:
    """The complete ("X") events of the newest `*.trace.json.gz` under `log_dir`, each with its
    process name under "process"."""
    paths = sorted(glob.glob(os.path.join(log_dir, "**", "*.trace.json.gz"), recursive=True), key=os.path.getmtime)
    if not paths:
        raise FileNotFoundError(f"no *.trace.json.gz under {log_dir}: did jax.profiler.trace run there?")
    with gzip.open(paths[-1], "rt") as f:
        events = json.load(f).get("traceEvents", [])
    names = {e["pid"]: e.get("args", {}).get("name", "") for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    return [dict(e, process=names.get(e.get("pid"), "")) for e in events if e.get("ph") == "X" and "dur" in e]


def summarize(events: list[dict[str, Any]], locations: dict[str, dict[str, str]], calls: int,
              top: int = 30) -> dict[str, Any]:
    """Device time per call (ms) in total, by source line and by kernel, largest first."""
    device = [e for e in events if e["process"].startswith("/device:")]
    if device:
        kernels = [(e.get("args", {}).get("hlo_op") or e["name"], e["dur"]) for e in device]
        where = "device"
    else:  # CPU backend: thunks run on host threads under their instruction names
        kernels = [(e["name"], e["dur"]) for e in events
                   if e["name"] in locations and locations[e["name"]]["opcode"] not in _CONTAINERS]
        where = "host"
    by_kernel: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
    for name, dur in kernels:
        by_kernel[name][0] += dur
        by_kernel[name][1] += 1
    by_source: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
    for name, (dur, n) in by_kernel.items():
        src = locations.get(name, {}).get("source", "?")
        by_source[src][0] += dur
        by_source[src][1] += n
    total = sum(d for d, _ in by_kernel.values())
    per = 1e-3 / max(calls, 1)  # us summed over calls -> ms per call

    def rows(table, key):
        ranked = sorted(table.items(), key=lambda kv: -kv[1][0])[:top]
        return [{key: k, "ms": round(d * per, 4), "share": round(d / total, 4) if total else 0.0,
                 "launches": int(n // max(calls, 1)),
                 **({"source": locations.get(k, {}).get("source", "?")} if key == "kernel" else {})}
                for k, (d, n) in ranked]

    return {"events_from": where, "calls": calls, "kernel_ms_per_call": round(total * per, 4),
            "by_source": rows(by_source, "source"), "by_kernel": rows(by_kernel, "kernel")}


def kernel_profile(compiled, run: Callable[[], Any], log_dir: str, calls: int = 3, top: int = 30) -> dict[str, Any]:
    """Profile `calls` calls of `run` (which must call `compiled` and block until done) into
    `log_dir` and summarise its kernels by source line (see the module docstring)."""
    import jax

    if calls < 1:
        raise ValueError(f"calls must be >= 1, got {calls}")
    run()  # warm: nothing compiles inside the trace
    with jax.profiler.trace(log_dir):
        for _ in range(calls):
            run()
    return summarize(trace_events(log_dir), source_locations(compiled.as_text()), calls, top)
