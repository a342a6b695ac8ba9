"""`aeb-cosim run` on a terminal shows its progress and says when it compiles the ego kernel.

The command runs in a real pseudo-terminal (with a window size: tqdm draws nothing on a
terminal 0 columns wide). A fresh numba cache folder makes the first run compile the
kernel, as after installing.
"""

from __future__ import annotations

import fcntl
import os
import select
import struct
import subprocess
import sys
import termios


def _run_on_a_terminal(argv: list[str], env: dict, timeout_s: float = 180.0) -> tuple[int, str]:
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    p = subprocess.Popen([sys.executable, "-m", "cosim.cli", *argv], stdin=slave, stdout=slave, stderr=slave, env=env)
    os.close(slave)
    out = b""
    while True:
        ready, _, _ = select.select([master], [], [], timeout_s)
        if not ready:
            p.kill()
            break
        try:
            data = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        out += data
    os.close(master)
    return p.wait(timeout=30), out.decode(errors="replace")


def test_run_shows_progress_and_announces_the_kernel_compile(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    rc, text = _run_on_a_terminal(["run", "ccrs", "--set", "ego_speed_kmh=40", "--out", str(tmp_path / "out")], env)
    assert rc == 0, text
    assert "compiling the ego kernel" in text
    assert "ccrs smc (sim s):" in text and "wall" in text  # simulated and wall time
    assert "end_reason" in text and "at_rest" in text
    # second run: the kernel is cached now, nothing to announce; progress still shown
    rc, text = _run_on_a_terminal(["run", "ccrs", "--set", "ego_speed_kmh=40", "--out", str(tmp_path / "out")], env)
    assert rc == 0, text
    assert "compiling the ego kernel" not in text and "ccrs smc (sim s):" in text


def test_no_progress_bar_when_not_on_a_terminal(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", "ccrs", "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert p.returncode == 0, p.stderr
    assert "(sim s)" not in p.stderr and "(sim s)" not in p.stdout


def test_every_command_announces_the_kernel_compile_in_a_log_too(tmp_path):
    """Not on a terminal (stderr to a file), `aeb-cosim paper` after installing says that it
    compiles the ego kernel before its silent first seconds, once."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    p = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "paper", "--controller", "smc", "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("compiling the ego kernel (once after install, about 15 s)") == 1, p.stderr
    assert (tmp_path / "out" / "summary.json").exists()  # the run played out
