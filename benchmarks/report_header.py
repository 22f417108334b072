"""The header every benchmark result file starts with: what, when, where, how."""

from __future__ import annotations

import datetime
import os
import platform
import sys


def header(title: str, script: str, argv=None) -> list[str]:
    """Markdown lines: the title, date, machine and the command that made the file."""
    args = " ".join(argv if argv is not None else sys.argv[1:])
    return [f"# {title}", "",
            f"- date: {datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}",
            f"- machine: {os.cpu_count()} cores, {platform.machine()}, {platform.platform()}",
            f"- command: `{f'python benchmarks/{script} {args}'.rstrip()}`"]


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo, or the machine type where it cannot be read."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def emit(lines: list[str], out=None) -> str:
    """Print a result's markdown lines, and write them to `out` (a Path) when given."""
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        out.write_text(text)
    return text
