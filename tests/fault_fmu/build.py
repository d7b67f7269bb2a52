"""Build the FaultInjector FMU with pythonfmu (in a child process, like fmus/build.py)."""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def build_fault_fmu(out_dir: Path) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="asmc_fault_build_") as tmp:
        script = Path(tmp) / "fault_injector.py"
        shutil.copy2(HERE / "fault_injector.py", script)
        proc = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(out_dir)],
                              capture_output=True, text=True, cwd=tmp)
        if proc.returncode != 0:
            raise RuntimeError(f"building FaultInjector failed:\n{proc.stdout}\n{proc.stderr}")
    return out_dir / "FaultInjector.fmu"


if __name__ == "__main__":
    print(build_fault_fmu(Path(sys.argv[1] if len(sys.argv) > 1 else "build/test-fmus")))
