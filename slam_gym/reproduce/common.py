"""What the reproductions, the benchmarks and the command line share: the seed and KEY=VALUE parsers, the one
process pool, and the stamp at the top of every Markdown page they write.

The stamp is the exact command that made the page, the git commit of the code that ran (``unknown`` outside a
checkout; ``+ uncommitted changes`` where the tree differs from it), the date and the versions of the packages
the figures depend on, so that a page in ``docs/results`` says how to make it again, and the machine: its processor
and CPU count (a speed figure holds for the machine that measured it; the same code has read several times faster or
slower on machines that are both "2 cores").
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Callable, Iterable, Iterator

__all__ = ["parse_seeds", "parse_kv", "parse_numbers", "int_at_least", "positive_int", "ints_arg", "seeds_arg",
           "numbers_arg", "agents_arg", "FlattenLists", "write_csv", "pyplot", "save_figure", "one_blas_thread",
           "pool_map", "git_commit", "package_versions", "machine", "stamp", "write_markdown", "markdown_table",
           "BLAS_VARIABLES", "STAMP_PACKAGES"]

#: environment variables that set the BLAS / OpenMP thread count of a process started after they are set
BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
#: distributions whose versions the stamp names (those installed)
STAMP_PACKAGES = ("slam-gym", "numpy", "scipy", "gymnasium", "numba", "torch")


# ---- parsers ---------------------------------------------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    """``A:B`` (the seeds A .. B-1, 0 <= A < B) or a comma-separated list of distinct seeds >= 0.

    Raises ValueError saying what is wrong with ``text``.
    """
    text = str(text).strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 2:
            raise ValueError(f"must be A:B or a,b,c, got {text!r}")
        try:
            a, b = (int(x) for x in parts)
        except ValueError:
            raise ValueError(f"A:B must be two integers, got {text!r}") from None
        if a < 0 or a >= b:
            raise ValueError(f"A:B must have 0 <= A < B (the seeds A..B-1), got {text!r}")
        return list(range(a, b))
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"must be A:B or a comma-separated list of integers, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise ValueError(f"seeds must be >= 0, got {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed is listed twice (it would be counted twice), got {text!r}")
    return seeds


def parse_kv(items: Iterable[str] | None, what: str) -> dict:
    """``KEY=VALUE`` pairs of a command line; values parsed as JSON where they parse (numbers, lists, true/false),
    else kept as strings.

    A command-line helper: an item without ``=`` or without a key ends the command with a one-line message naming
    ``what`` (the option, e.g. ``--env-kwarg``) and the item (SystemExit).
    """
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"slam-gym: {what} must look like KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def parse_numbers(text: str, low: float | None = None) -> list[float]:
    """Comma-separated finite numbers, each >= ``low`` if given; ValueError naming the text otherwise."""
    import math

    try:
        values = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise ValueError(f"must be comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in values) or (low is not None and any(v < low for v in values)):
        bound = "" if low is None else f" and >= {low:g}"
        raise ValueError(f"must be finite{bound}, got {text!r}")
    return values


# ---- argparse types: a bad value is an argparse error naming the option ------------------------------------------
def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {text!r}")
        return value

    return parse


#: an integer >= 1
positive_int = int_at_least(1)


def ints_arg(text: str) -> list[int]:
    """Comma-separated integers >= 1 (e.g. particle counts)."""
    try:
        values = [int(n) for n in text.split(",") if n]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"must be integers >= 1, got {text!r}")
    return values


def seeds_arg(text: str) -> list[int]:
    """:func:`parse_seeds` as an argparse type."""
    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def numbers_arg(low: float | None = None) -> Callable[[str], list[float]]:
    """:func:`parse_numbers` as an argparse type (e.g. densities: ``numbers_arg(0.0)``)."""
    def parse(text: str) -> list[float]:
        try:
            return parse_numbers(text, low)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


def agents_arg(text: str) -> list[str]:
    """Comma-separated registered agent names (:mod:`slam_gym.registry`); an unknown one is refused, naming the
    registered ones."""
    from .. import registry

    names = [n for n in text.split(",") if n]
    unknown = [n for n in names if not registry.is_registered(n)]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown agent(s) {unknown or [text]}; registered: {registry.names()}")
    return names


class FlattenLists(argparse.Action):
    """For ``nargs="+"`` options whose type returns a list: ``--agents nn,jcbb mda`` is ``["nn", "jcbb", "mda"]``."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, [x for v in values for x in v])


def paired_pairs(table, ranked) -> list[dict]:
    """For each pair (a, b) of columns of ``table`` (rows: seeds, columns: agents, values: one metric per episode),
    a before b in ``ranked`` (names not in ``table`` skipped): over the seeds both have, the mean and standard error
    of a - b, the seeds where a is lower (``a_wins``) and higher (``b_wins``), and ``below`` (a below b by more than
    two standard errors). Pairs with fewer than two shared seeds are left out."""
    import numpy as np

    out = []
    names = [n for n in ranked if n in table]
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            diff = (table[a] - table[b]).dropna().to_numpy()
            if diff.size < 2:
                continue
            mean, se = float(diff.mean()), float(diff.std(ddof=1) / np.sqrt(diff.size))
            out.append(dict(a=a, b=b, seeds=int(diff.size), a_minus_b_mean=mean, a_minus_b_se=se,
                            a_wins=int(np.count_nonzero(diff < 0)), b_wins=int(np.count_nonzero(diff > 0)),
                            below=bool(mean < -2.0 * se)))
    return out


# ---- output files --------------------------------------------------------------------------------------------------
def write_csv(path: str | Path, rows: list[dict], fieldnames: Iterable[str] | None = None) -> Path:
    """Rows (dicts) as a CSV with a header: ``fieldnames``, or the first row's keys; return the path."""
    import csv

    path = Path(path)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fieldnames if fieldnames is not None else rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path


def pyplot():
    """matplotlib's pyplot on the non-interactive Agg back-end (the figures are files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 120) -> None:
    """Lay out, write and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)


# ---- one process pool --------------------------------------------------------------------------------------------
@contextlib.contextmanager
def one_blas_thread() -> Iterator[bool]:
    """Limit this process's BLAS to one thread for the block (threadpoolctl); yields whether it could.

    Threaded BLAS on the small matrices of these filters only contends for the cores, and the published timings
    are single-threaded.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield False
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield True


@contextlib.contextmanager
def blas_environment():
    """One BLAS thread for the worker processes started in the block (the variables they read when numpy loads);
    the environment is restored after it."""
    old = {k: os.environ.get(k) for k in BLAS_VARIABLES}
    os.environ.update({k: "1" for k in BLAS_VARIABLES})  # read by each spawned worker when numpy loads
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def pool_map(fn: Callable, tasks: Iterable, jobs: int = 1, ordered: bool = True) -> Iterator:
    """``fn(task)`` for every task, yielded as each is done: in task order (``ordered``) or as they complete.

    ``jobs`` worker processes, started with the spawn method and one BLAS thread each (as the leaderboard's local
    back-end); ``fn`` and the tasks must pickle. With ``jobs=1`` the tasks run in this process under
    :func:`one_blas_thread`, or, where threadpoolctl is not installed, in one spawned worker. Results are the same
    either way: every task carries its own seeds.
    """
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    tasks = list(tasks)
    if jobs == 1:
        with one_blas_thread() as limited:
            if limited:
                for task in tasks:
                    yield fn(task)
                return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with blas_environment(), ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        if ordered:
            yield from pool.map(fn, tasks)
        else:
            futures = [pool.submit(fn, t) for t in tasks]
            for fut in as_completed(futures):
                yield fut.result()


# ---- the stamp -----------------------------------------------------------------------------------------------------
def git_commit(path: str | Path | None = None) -> str:
    """The commit checked out where ``path`` (default: this package's source) lies, with ``+ uncommitted changes``
    when a tracked file outside ``docs/`` and ``baselines/results/`` differs from it (pages, tables and figures are
    what a run writes, not the code that ran); ``unknown`` outside a git checkout or without git."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=30)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ":(top)",
                                ":(exclude,top)docs", ":(exclude,top)baselines/results"], cwd=where,
                               capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = head.stdout.strip()
    return commit + (" + uncommitted changes" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def package_versions(names: Iterable[str] = STAMP_PACKAGES) -> dict[str, str]:
    """name -> installed version of each distribution in ``names`` that is installed (read from its metadata, so
    torch is not imported to learn its version)."""
    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def machine() -> str:
    """The processor's model name (from /proc/cpuinfo where there is one, else ``platform.processor()``), the
    machine's CPU count (``os.cpu_count()``, as the pages' load figures count them) and the OS, e.g.
    ``Intel(R) Xeon(R) Processor @ 2.00GHz, 2 CPUs, Linux x86_64``."""
    model = ""
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    model = model or platform.processor() or "unknown processor"
    return f"{model}, {os.cpu_count()} CPUs, {platform.system()} {platform.machine()}"


def stamp(command: str) -> str:
    """The lines that open every Markdown page of a reproduction or benchmark (see the module docstring)."""
    versions = ", ".join(f"{k} {v}" for k, v in package_versions().items())
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f"Command: `{command}`  \nCommit: {git_commit()}  \nDate: {date}  \nVersions: {versions}  \n"
            f"Machine: {machine()}\n")


def write_markdown(path: str | Path, body: str, command: str) -> Path:
    """Write ``stamp(command)``, a blank line and ``body`` to ``path``; return the path."""
    path = Path(path)
    path.write_text(stamp(command) + "\n" + body.rstrip("\n") + "\n")
    return path


def markdown_table(header: list[str], rows: Iterable[Iterable]) -> str:
    """A Markdown table; cells are written with ``str``."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
