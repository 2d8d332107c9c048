"""How fast this machine is right now: a fixed numpy loop (300 x exp(sin(x)) summed over 200 k
doubles), timed alone and then as two processes side by side.  Wall times on shared cores drift
by tens of percent within a day; run this beside a benchmark to tell a slow spell from a slower
renderer (README, "Speed and accuracy").

    .venv/bin/python bench/machine_speed.py
"""

import subprocess
import sys
import time

LOOP = ("import time, numpy as np; a = np.random.default_rng(0).random(200000); t = time.perf_counter()\n"
        "for _ in range(300): float(np.exp(np.sin(a) * 1.1).sum())\n"
        "print(time.perf_counter() - t)")


def run(n):
    """Seconds of the loop in each of n processes started together."""
    ps = [subprocess.Popen([sys.executable, "-c", LOOP], stdout=subprocess.PIPE, text=True)
          for _ in range(n)]
    return [float(p.communicate()[0]) for p in ps]


def main():
    t0 = time.strftime("%Y-%m-%d %H:%M:%S")
    one = run(1)[0]
    two = run(2)
    print(f"{t0}  one process {one:.2f} s;  two side by side {two[0]:.2f} / {two[1]:.2f} s")


if __name__ == "__main__":
    main()
