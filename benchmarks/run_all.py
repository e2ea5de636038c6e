"""Run every benchmark, one subprocess each, and collect their tables.

Writes each part's table to ``<out>/<name>.md`` as soon as the part ends,
and all of them so far (with the date, host, git commit and the command
lines) to ``<out>/ALL.md`` after each part; at the end the throughput plot
(``plot_throughput.py`` over the parts that ran bench_rollout or
gpu_evaluate) to ``<out>/throughput.png``. A part that fails, times out or
lacks a dependency gets its error in its section; the others still run.
``<out>`` defaults to ``$OUT`` when that is set, else ``results/benchmarks``.

``--gpu`` runs the GPU rows instead (``GPU_PARTS``), each part sized to end
within 4 minutes on one H100 (and stopped at ``--timeout``, default 240 s,
keeping what it printed): the evaluate kernel against a fill and the pure-JAX
path; rollouts at B = 256, 4096 and 16384 (raw MJX, ``mjx_hand.rollout`` and
CPU ``mujoco.rollout`` on all the host's cores, in the same process); the
gradient of ``mjx_hand.Objective`` at B = 4096 over 200 and over 1000 steps,
remat on and off (one gradient per part, each with the forward for its
ratio); the two backends at B = 256-16384 (``bench_backends``). ``gpu_evaluate`` runs in CPU mode only when JAX sees an
accelerator (checked in a subprocess, so this process never holds the GPU).

    python -m benchmarks.run_all --smoke --out results/smoke
    python -m benchmarks.run_all --gpu [--only evaluate_kernel,rollout_16384]
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import os
import platform
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

# name -> (arguments for the full CPU run, modules it needs); the module is benchmarks.<name>
SCRIPTS = {
    "bench_evaluate": ([], []),
    "bench_peers": ([], ["ruckig", "roboticstoolbox"]),
    "bench_realtime": ([], []),
    "precision": ([], []),
    "gpu_evaluate": ([], []),
    "bench_rollout": (["--batches", "64,256"], ["mujoco"]),
    "bench_gradient": (["--batch", "16", "--horizons", "200,1000"], ["mujoco"]),
    "bench_compile": ([], ["mujoco"]),
    "bench_backends": (["--batches", "64,1024"], ["mujoco"]),
}
ROLLOUT = ["--steps", "200", "--paths", "ours,raw,cpu", "--cpu-max-batch", "16384"]
# name -> (module, arguments, modules it needs): the --gpu parts, in order.
GPU_PARTS = {
    "evaluate_kernel": ("gpu_evaluate", ["--sizes", "16384,65536"], []),
    "rollout_256_4096": ("bench_rollout", ["--batches", "256,4096", *ROLLOUT], ["mujoco"]),
    "rollout_16384": ("bench_rollout", ["--batches", "16384", *ROLLOUT], ["mujoco"]),
    # The gradient parts: one gradient compile each (with the forward, for the ratio).
    **{
        f"gradient_{steps}{suffix}": (
            "bench_gradient",
            ["--batch", "4096", "--horizons", str(steps), "--paths", path],
            ["mujoco"],
        )
        for steps in (200, 1000)
        for suffix, path in (("", "remat"), ("_no_remat", "no-remat"))
    },
    "backends": (
        "bench_backends",
        ["--batches", "256,1024,4096,16384", "--mjx-max-batch", "16384", "--repeats", "1"],
        ["mujoco"],
    ),
}
THROUGHPUT = ("bench_rollout", "gpu_evaluate")


def accelerator() -> str:
    """JAX's default backend, asked in a subprocess ('cpu', 'gpu', ... or 'unknown')."""
    result = subprocess.run(
        [sys.executable, "-c", "import jax; print(jax.default_backend())"],
        capture_output=True,
        text=True,
        check=False,
        cwd=ROOT,
    )
    return result.stdout.strip().splitlines()[-1] if result.returncode == 0 else "unknown"


def clean(text: str) -> str:
    """Drop import chatter (MJX's optional warp backend) from a script's output."""
    return "\n".join(line for line in text.splitlines() if not line.startswith("Failed to import"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--smoke", action="store_true", help="every script with --smoke")
    parser.add_argument("--gpu", action="store_true", help="the GPU parts (GPU_PARTS)")
    parser.add_argument("--only", default=None, help="comma-separated part names")
    parser.add_argument(
        "--out", default=os.environ.get("OUT") or os.path.join(ROOT, "results", "benchmarks")
    )
    parser.add_argument(
        "--timeout", type=float, default=None, help="seconds per part (default 240 with --gpu)"
    )
    parser.add_argument(
        "--extra", action="append", default=[], help="NAME=ARGS: more arguments for one part"
    )
    args = parser.parse_args(argv)
    if args.gpu:
        parts = {name: (module, list(a), needs) for name, (module, a, needs) in GPU_PARTS.items()}
        if args.timeout is None:
            args.timeout = 240.0
    else:
        parts = {
            name: (name, [] if args.smoke else list(a), needs)
            for name, (a, needs) in SCRIPTS.items()
        }
    names = list(parts)
    if args.only:
        names = [n.strip() for n in args.only.split(",")]
        unknown = sorted(set(names) - set(parts))
        if unknown:
            parser.error(f"unknown parts {unknown}; the parts are {list(parts)}")
    extra = {}
    for item in args.extra:
        name, _, rest = item.partition("=")
        extra[name] = rest.split()
    os.makedirs(args.out, exist_ok=True)
    backend = accelerator()
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
    ).stdout.strip()
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (ROOT, env.get("PYTHONPATH")) if p)
    env.setdefault("PYTHONUNBUFFERED", "1")
    mode = "smoke" if args.smoke else ("gpu" if args.gpu else "full (CPU sizes)")
    sections = []
    start_all = time.perf_counter()

    def write_all(note=""):
        header = (
            f"# Benchmarks, {mode} sizes\n\n{datetime.datetime.now().isoformat(timespec='seconds')}, "
            f"{platform.node()} ({platform.machine()}, {os.cpu_count()} cores), JAX backend {backend}, "
            f"commit {commit or '?'}; {time.perf_counter() - start_all:.0f} s in all. {note}\n"
        )
        with open(os.path.join(args.out, "ALL.md"), "w") as f:
            f.write(header + "\n" + "\n".join(sections))
        return header

    for name in names:
        module, arguments, needs = parts[name]
        command = [sys.executable, "-m", f"benchmarks.{module}"]
        if args.smoke:
            command.append("--smoke")
        command += arguments + extra.get(name, [])
        shown = " ".join(["python", *command[1:]])
        missing = [m for m in needs if importlib.util.find_spec(m) is None]
        if (
            module == "gpu_evaluate"
            and backend in ("cpu", "unknown")
            and not (args.only or args.smoke)
        ):
            text = f"skipped: no accelerator (JAX backend {backend})"
        elif missing:
            text = f"skipped: {', '.join(missing)} not installed"
        else:
            print(f"[run_all] {shown}", file=sys.stderr, flush=True)
            start = time.perf_counter()
            try:
                result = subprocess.run(
                    command,
                    capture_output=True,
                    text=True,
                    cwd=ROOT,
                    env=env,
                    timeout=args.timeout,
                    check=False,
                )
                text = clean(result.stdout).strip()
                if result.returncode != 0:
                    tail = "\n".join(result.stderr.strip().splitlines()[-15:])
                    text += f"\n\nFAILED (exit {result.returncode}):\n```\n{tail}\n```"
            except subprocess.TimeoutExpired as error:
                partial = (
                    error.stdout.decode()
                    if isinstance(error.stdout, bytes)
                    else (error.stdout or "")
                )
                text = clean(partial).strip() + f"\n\nTIMED OUT after {args.timeout:.0f} s"
            text += f"\n\n({time.perf_counter() - start:.0f} s wall)"
            print(f"[run_all] {name}: {time.perf_counter() - start:.0f} s", file=sys.stderr)
        with open(os.path.join(args.out, f"{name}.md"), "w") as f:
            f.write(text + "\n")
        sections.append(f"## {name}\n\n`{shown}`\n\n{text}\n")
        write_all()
    plot_files = [  # the parts that ran a throughput script (CPU or GPU sizes)
        os.path.join(args.out, f"{n}.md")
        for n in names
        if parts[n][0] in THROUGHPUT and os.path.exists(os.path.join(args.out, f"{n}.md"))
    ]
    plot_note = ""
    if plot_files:
        png = os.path.join(args.out, "throughput.png")
        result = subprocess.run(
            [sys.executable, "-m", "benchmarks.plot_throughput", *plot_files, "--out", png],
            capture_output=True,
            text=True,
            cwd=ROOT,
            env=env,
            check=False,
        )
        plot_note = (
            f"Plot: `{os.path.relpath(png, args.out)}`"
            if result.returncode == 0
            else f"Plot failed: {result.stderr.strip().splitlines()[-1:]}"
        )
    header = write_all(plot_note)
    print(header + "\n" + "\n".join(sections))


if __name__ == "__main__":
    main()
