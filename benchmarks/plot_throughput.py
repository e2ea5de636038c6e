"""Plot throughput vs batch size (log-log), one line per path, from benchmark tables.

Reads the markdown tables printed by ``bench_rollout.py`` (physics steps/s per
path) and ``gpu_evaluate.py`` (joint-samples/s), one panel per file: the
``B`` column on x, the first column whose header ends in ``steps/s`` or
``samples/s`` on y (its ``M``/``G`` prefix applied), one line per value of the
``path`` column (a single line when there is none). Lines starting with ``#``
become the panel's caption. Rows whose throughput is not a number are skipped.

    python -m benchmarks.plot_throughput results/bench_rollout.md results/gpu_evaluate.md --out throughput.png
    python -m benchmarks.plot_throughput --run [--smoke] --out throughput.png
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

PREFIX = {"k": 1e3, "M": 1e6, "G": 1e9}


def parse_table(text: str):
    """(caption lines, {path: [(B, rate)]}, y label) of the throughput tables in ``text``."""
    caption = [line.lstrip("# ").strip() for line in text.splitlines() if line.startswith("#")]
    lines = [line.strip() for line in text.splitlines()]
    series: dict[str, list[tuple[float, float]]] = {}
    label = ""
    header = None
    for index, line in enumerate(lines):
        if not line.startswith("|"):
            header = None
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        following = lines[index + 1] if index + 1 < len(lines) else ""
        if following.startswith("|") and set(following) <= set("|-: "):
            header = cells  # a header row: the next line is the separator
            continue
        if header is None or set(line) <= set("|-: ") or "B" not in header:
            continue
        rate_column = next(
            (i for i, h in enumerate(header) if h.endswith(("steps/s", "samples/s"))), None
        )
        if rate_column is None or len(cells) != len(header):
            continue
        name = header[rate_column]
        first = name.split()[0]
        scale = PREFIX.get(first, 1.0) if " " in name else 1.0
        label = name.split(" ", 1)[1] if scale != 1.0 else name
        batch = _number(cells[header.index("B")])
        rate = _number(cells[rate_column].split()[0]) if cells[rate_column] else None
        if batch is None or rate is None or rate <= 0:
            continue
        path = cells[header.index("path")] if "path" in header else "all"
        series.setdefault(path, []).append((batch, rate * scale))
    return caption, series, label


def _number(text: str):
    try:
        return float(text)
    except ValueError:
        return None


def plot(files: list[str], out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = []
    for path in files:
        with open(path) as f:
            caption, series, label = parse_table(f.read())
        if series:
            panels.append((path, caption, series, label))
        else:
            print(f"no throughput table in {path}; skipped", file=sys.stderr)
    if not panels:
        raise SystemExit("nothing to plot")
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 4.8), squeeze=False)
    for ax, (path, caption, series, label) in zip(axes[0], panels, strict=True):
        for name, points in series.items():
            points.sort()
            xs, ys = zip(*points, strict=True)
            ax.plot(xs, ys, marker="o", label=name if name != "all" else os.path.basename(path))
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("batch size B")
        ax.set_ylabel(label or "throughput [1/s]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        title = os.path.splitext(os.path.basename(path))[0]
        ax.set_title(title + "\n" + "\n".join(c[:90] for c in caption[:2]), fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("files", nargs="*", help="markdown outputs of the benchmark scripts")
    parser.add_argument("--out", default="throughput.png")
    parser.add_argument(
        "--run", action="store_true", help="run bench_rollout and gpu_evaluate first"
    )
    parser.add_argument("--smoke", action="store_true", help="with --run: smoke sizes")
    args = parser.parse_args(argv)
    files = list(args.files)
    if args.run:
        here = os.path.dirname(os.path.abspath(__file__))
        folder = os.path.dirname(os.path.abspath(args.out))
        for name in ("bench_rollout", "gpu_evaluate"):
            extra = ["--smoke"] if args.smoke else []
            result = subprocess.run(
                [sys.executable, "-m", f"benchmarks.{name}", *extra],
                cwd=os.path.dirname(here),
                capture_output=True,
                text=True,
                check=True,
            )
            path = os.path.join(folder, f"{name}.md")
            with open(path, "w") as f:
                f.write(result.stdout)
            files.append(path)
    if not files:
        parser.error("give table files or --run")
    plot(files, args.out)


if __name__ == "__main__":
    main()
