"""``coachd systemd install``: put the units of ``systemd/`` where systemd finds them.

The units call ``coachd`` through ``PATH=/opt/coachd/.venv/bin:…``; installing
rewrites that to the environment this command runs from, so a checkout
anywhere works. ``--dest`` defaults to ``/etc/systemd/system``; afterwards
``systemctl daemon-reload`` is run when systemd is the running init.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from coachd.errors import ParameterError

UNITS_DIR = Path(__file__).resolve().parents[2] / "systemd"
DEFAULT_BIN = "/opt/coachd/.venv/bin"


def install_units(dest: Path, bin_dir: Path | None = None) -> list[Path]:
    if not UNITS_DIR.is_dir():
        raise ParameterError(f"no unit files at {UNITS_DIR} (install from a checkout)")
    bin_dir = bin_dir or Path(sys.executable).parent
    if not (bin_dir / "coachd").exists():
        raise ParameterError(f"{bin_dir} has no coachd executable")
    dest.mkdir(parents=True, exist_ok=True)
    written = []
    for unit in sorted(UNITS_DIR.glob("coachd*")):
        text = unit.read_text().replace(f"PATH={DEFAULT_BIN}:", f"PATH={bin_dir}:")
        target = dest / unit.name
        target.write_text(text)
        written.append(target)
    return written


def main(args: Any) -> int:
    dest = Path(args.dest)
    written = install_units(dest, Path(args.bin_dir) if args.bin_dir else None)
    for path in written:
        print(f"installed {path}")
    if dest == Path("/etc/systemd/system") and Path("/run/systemd/system").is_dir():
        systemctl = shutil.which("systemctl")
        if systemctl:
            subprocess.run([systemctl, "daemon-reload"], check=False)
    print(
        "next: useradd --system coachd; systemctl enable --now coachd@PROFILE.target "
        "(docs/operations.md)"
    )
    return 0
