"""Reproductions of the papers' tables and figures, and the benchmarks: ``slam-gym reproduce NAME`` and
``slam-gym bench NAME``.

Each one is a module here holding an :class:`Entry`: a name, a one-line description, its options, its sizes (the
full run, which gives the published figures, and the ``--quick`` smoke run of seconds) and a
``run(out_dir, quick, *, command, **options)`` function that writes its CSV, its Markdown page (opened by the
stamp of :func:`slam_gym.reproduce.common.stamp`: command, commit, date, versions) and its PNG into ``out_dir``.
Every episode is played through :func:`slam_gym.evaluation.run_episode`; agents are reached by name through
:mod:`slam_gym.registry`.

From Python: ``slam_gym.reproduce.run("reproduce", "mda-fig7", "results/fig7", quick=True, runs=3)``.
"""

from __future__ import annotations

import argparse
import importlib
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

__all__ = ["Entry", "KINDS", "entries", "names", "get", "run", "main"]

#: kind -> the modules holding its entries, in the order ``--list`` shows them
_MODULES = {
    "reproduce": ("mda_fig7", "mda_fig9", "mda_fig10", "ip_examples", "phd_tables", "phd_table3", "real_data",
                  "fig7_diagnosis", "agent_comparison", "oracle_consistency"),
    "bench": ("bench_env", "bench_agents", "bench_phd", "bench_leaderboard", "leaderboard_run", "leaderboard_pilot", "kernel_agreement",
              "phd_equivalence"),
}
KINDS = tuple(_MODULES)
_WHAT = {"reproduce": "reproduction", "bench": "benchmark"}


@dataclass(frozen=True)
class Entry:
    """One reproduction or benchmark.

    ``sizes`` maps an option to ``(full, quick)``: the value used when the option is not given, for a full run and
    for ``--quick``. ``add_options(parser)`` declares the entry's own options (``--quick`` and ``--out`` are
    common); an option in ``sizes`` must default to None. ``has_plot``: whether a run writes a PNG.
    ``check(out_dir, quick, **options)``, if given, raises ValueError for options that cannot run together (e.g. an
    output folder holding another run's file) before anything is run or written; on the command line that is an
    argparse error.
    """

    name: str
    kind: str
    description: str
    run: Callable[..., Any]
    add_options: Callable[[argparse.ArgumentParser], None]
    sizes: Mapping[str, tuple[Any, Any]] = field(default_factory=dict)
    has_plot: bool = True
    check: Callable[..., None] | None = None

    def __post_init__(self):
        if self.kind not in _MODULES:
            raise ValueError(f"Entry.kind must be one of {KINDS}, got {self.kind!r}")

    def parser(self) -> argparse.ArgumentParser:
        """The entry's command-line parser (``prog`` is its ``slam-gym`` command)."""
        p = argparse.ArgumentParser(
            prog=f"slam-gym {self.kind} {self.name}", description=self.description,
            epilog=("sizes when not given (full run / --quick): "
                    + "; ".join(f"--{k.replace('_', '-')} {_show(f)} / {_show(q)}" for k, (f, q) in self.sizes.items())
                    ) if self.sizes else None)
        p.add_argument("--quick", action="store_true", help="the smoke-test size, a run of seconds (see below)")
        p.add_argument("--out", type=Path, default=None, help=f"output folder (default: results/{self.name})")
        self.add_options(p)
        for key in self.sizes:
            if p.get_default(key) is not None:
                raise ValueError(f"{self.name}: the size option --{key.replace('_', '-')} must default to None")
        return p

    def resolve(self, options: dict, quick: bool) -> dict:
        """``options`` with each size option left at None set to its full or quick value."""
        out = dict(options)
        for key, (full, q) in self.sizes.items():
            if out.get(key) is None:
                out[key] = q if quick else full
        return out


def _show(v) -> str:
    if isinstance(v, (list, tuple)):
        if len(v) > 3 and all(isinstance(x, int) for x in v) and list(v) == list(range(v[0], v[-1] + 1)):
            return f"{v[0]}:{v[-1] + 1}"  # a run of seeds, as --seeds A:B takes it
        return ",".join(map(str, v))
    return str(v)


def entries(kind: str) -> dict[str, Entry]:
    """name -> :class:`Entry` of every reproduction (``kind="reproduce"``) or benchmark (``"bench"``)."""
    if kind not in _MODULES:
        raise ValueError(f"unknown kind {kind!r}; valid: {list(KINDS)}")
    out = {}
    for module in _MODULES[kind]:
        entry = importlib.import_module(f"{__name__}.{module}").ENTRY
        if entry.kind != kind or entry.name in out:
            raise RuntimeError(f"{__name__}.{module}: entry {entry.name!r} of kind {entry.kind!r} clashes")
        out[entry.name] = entry
    return out


def names(kind: str) -> list[str]:
    """The names of every entry of a kind, in ``--list`` order."""
    return list(entries(kind))


def get(kind: str, name: str) -> Entry:
    """The entry of a name; an unknown name is a ValueError that lists the valid ones."""
    found = entries(kind)
    if name not in found:
        raise ValueError(f"unknown {_WHAT[kind]} {name!r}; available: {', '.join(found)}")
    return found[name]


def run(kind: str, name: str, out_dir: str | Path | None = None, quick: bool = False, *, command: str | None = None,
        **options) -> Any:
    """Run one entry from Python with keyword options (the command line's, with ``-`` as ``_``).

    Unknown options are refused (TypeError naming them, with the valid ones). ``command`` is what the Markdown stamp
    names (default: this call, written out).
    """
    entry = get(kind, name)
    parser = entry.parser()
    defaults = vars(parser.parse_args([]))
    unknown = sorted(set(options) - set(defaults) | ({"quick", "out"} & set(options)))
    if unknown:
        valid = sorted(set(defaults) - {"quick", "out"})
        raise TypeError(f"{kind} {name}: unknown option(s) {unknown}; valid: {valid} (out_dir and quick are "
                        "arguments of their own)")
    out = Path(out_dir) if out_dir is not None else Path("results") / name
    if command is None:  # the call itself is the command
        args = [repr(kind), repr(name), repr(str(out))] + (["quick=True"] if quick else [])
        command = f"python: slam_gym.reproduce.run({', '.join(args + [f'{k}={v!r}' for k, v in options.items()])})"
    opts = entry.resolve({**{k: v for k, v in defaults.items() if k not in ("quick", "out")}, **options}, quick)
    if entry.check is not None:
        entry.check(out, quick, **opts)
    return entry.run(out, quick, command=command, **opts)


def main(kind: str, name: str | None, argv: list[str], list_only: bool = False) -> int:
    """``slam-gym reproduce|bench [--list] NAME [--quick] [--out DIR] [options]`` (the CLI's subcommands)."""
    from ..datasets import DataNotFoundError

    if list_only or name is None:
        if not list_only:
            raise SystemExit(f"slam-gym {kind}: give a {_WHAT[kind]} name, or --list to see them")
        found = entries(kind)
        width = max(map(len, found))
        for entry in found.values():
            print(f"{entry.name:<{width}}  {entry.description}")
        return 0
    try:
        entry = get(kind, name)
    except ValueError as exc:
        raise SystemExit(f"slam-gym: {exc}") from None
    parser = entry.parser()
    ns = vars(parser.parse_args(argv))
    quick, out = ns.pop("quick"), ns.pop("out")
    out = out if out is not None else Path("results") / name
    opts = entry.resolve(ns, quick)
    if entry.check is not None:
        try:
            entry.check(out, quick, **opts)
        except ValueError as exc:
            parser.error(str(exc))
    command = "slam-gym " + shlex.join([kind, name, *argv])
    try:
        entry.run(out, quick, command=command, **opts)
    except KeyboardInterrupt:
        print(f"slam-gym: {kind} {name} interrupted; what is written in {out} is kept", file=sys.stderr)
        return 130
    # ValueError: a bad option value found at run time; DataNotFoundError: a data set is missing (it says where
    # to get it); OSError: an --out that cannot be written
    except (ValueError, DataNotFoundError, OSError) as exc:
        raise SystemExit(f"slam-gym: {kind} {name}: {exc}") from exc
    return 0
