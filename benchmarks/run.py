"""Run every benchmark in one process on one machine; write BENCHMARKS.md and BENCHMARKS.json.

Each ``benchmarks/bench_*.py`` exposes ``run(small: bool) -> list[Section]``. Timings
are medians of repeats (the spread is the range over the repeats relative to the
median); a comparison between two methods is a ratio taken in this same run.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import json
import sys
import time
import traceback
from dataclasses import asdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.common import Section, fmt, machine  # noqa: E402

ORDER = ["bench_parse", "bench_sim", "bench_detect", "bench_models", "bench_stream", "bench_generalisation",
         "bench_kinds", "bench_closed_loop"]


def _modules() -> list[str]:
    found = sorted(p.stem for p in (ROOT / "benchmarks").glob("bench_*.py"))
    return [m for m in ORDER if m in found] + [m for m in found if m not in ORDER]


def _cell(text: str) -> str:
    """A Markdown table cell: a bare ``|`` (a set of fault kinds, ``lost|lower``) would end the cell."""
    return str(text).replace("\\|", "|").replace("|", "\\|")


def _other_machine(splice: dict, meta: dict) -> str:
    """`` on <cpu>, <n> cores`` when a re-run's machine is not the one the header names (older records
    kept no machine: nothing)."""
    m, main = splice.get("machine"), meta["machine"]
    if not m or (m["cpu"], m["cores"]) == (main["cpu"], main["cores"]):
        return ""
    return f" on {m['cpu']}, {m['cores']} cores"


def render(sections: list[Section], meta: dict) -> str:
    out = [
        "# limbwatch benchmarks",
        "",
        f"Written by `make {'bench-small' if meta['small'] else 'bench'}` on {meta['date']} in one run "
        f"({meta['wall_s']:.0f} s).",
        "",
        *[line for s in meta.get("spliced", []) for line in (
            f"Re-run alone on {s['date']}{_other_machine(s, meta)} ({s['wall_s']:.0f} s, `python benchmarks/run.py "
            f"--splice --only {' '.join(s['modules'])}`): {', '.join(f'*{t}*' for t in s['titles'])}; every "
            "comparison in a section is still from one run.", "")],
        f"Machine: {meta['machine']['cpu']}, {meta['machine']['cores']} cores, Python "
        f"{meta['machine']['python']}, {meta['machine']['platform']}. The machine is shared and noisy: "
        "every timing is the median of repeats, *spread* is the range of the repeats relative to the median.",
        "",
    ]
    for sec in sections:
        out += [f"## {sec.title}", ""]
        if sec.rows:
            out += ["| figure | value | unit | spread | note |", "|---|---:|---|---|---|"]
            for r in sec.rows:
                out.append(f"| {r.name} | {fmt(r.value)} | {r.unit} | {r.spread} | {r.note} |")
            out.append("")
        for caption, header, cells in sec.tables:
            out += [caption, "", "| " + " | ".join(map(_cell, header)) + " |", "|" + "---|" * len(header)]
            out += ["| " + " | ".join(map(_cell, c)) + " |" for c in cells]
            out.append("")
        for n in sec.notes:
            out += [n, ""]
    return "\n".join(out)


def _load(path: Path) -> tuple[list[Section], dict]:
    """The sections and meta of a BENCHMARKS.json."""
    from benchmarks.common import Row

    old = json.loads(path.read_text())
    return [Section(s["title"], [Row(**r) for r in s["rows"]], list(s["notes"]),
                    [(t["caption"], t["header"], t["rows"]) for t in s["tables"]]) for s in old["sections"]], old["meta"]


def _splice(old_json: Path, new: list[Section], meta: dict, modules: list[str]) -> tuple[list[Section], dict]:
    """The old run's sections with ``new`` in place of those of the same title (new titles appended),
    and the old run's meta with a note of this re-run."""
    secs, old_meta = _load(old_json)
    by_title = {s.title: s for s in new}
    merged = [by_title.pop(s.title, s) for s in secs] + list(by_title.values())
    m = dict(old_meta)
    rerun = {s.title for s in new}
    kept = [{**x, "titles": [t for t in x["titles"] if t not in rerun]} for x in m.get("spliced", [])]
    m["spliced"] = [x for x in kept if x["titles"]] + [
        {"date": meta["date"], "wall_s": meta["wall_s"], "modules": list(modules), "titles": [s.title for s in new],
         **({"machine": meta["machine"]} if "machine" in meta else {})}]
    return merged, m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true", help="a quick run (minutes), smaller datasets")
    ap.add_argument("--only", nargs="*", help="run only these modules (e.g. bench_parse)")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--render", action="store_true",
                    help="only write BENCHMARKS.md again from BENCHMARKS.json (no benchmark is run)")
    ap.add_argument("--splice", action="store_true",
                    help="with --only: put the sections run into the existing BENCHMARKS.md/.json in place of "
                         "their old versions (the others kept, the header says which were re-run and when)")
    args = ap.parse_args(argv)
    if args.splice and not args.only:
        ap.error("--splice needs --only")
    if args.render:
        from limbwatch.fsutil import atomic_write_text

        secs, old_meta = _load(Path(args.out).with_suffix(".json"))
        atomic_write_text(Path(args.out), render(secs, old_meta) + "\n")
        return 0
    from limbwatch.fsutil import atomic_write_text

    t0 = time.perf_counter()
    sections: list[Section] = []
    failed = []
    for name in _modules():
        if args.only and name not in args.only:
            continue
        print(f"== {name}", flush=True)
        try:
            mod = importlib.import_module(f"benchmarks.{name}")
            if not hasattr(mod, "run"):
                continue
            sections.extend(mod.run(args.small))
        except Exception:  # one broken benchmark must not lose the others' figures
            traceback.print_exc()
            failed.append(name)
            sections.append(Section(f"{name} (failed)", notes=["This benchmark raised; see the run's log."]))
    meta = {
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "small": args.small,
        "machine": machine(),
        "wall_s": time.perf_counter() - t0,
    }
    out = Path(args.out)
    if args.splice:
        sections, meta = _splice(out.with_suffix(".json"), sections, meta, args.only)
    atomic_write_text(out, render(sections, meta) + "\n")
    atomic_write_text(out.with_suffix(".json"), json.dumps(
        {"meta": meta, "sections": [{"title": s.title, "rows": [asdict(r) for r in s.rows], "notes": s.notes,
                                     "tables": [{"caption": c, "header": h, "rows": r} for c, h, r in s.tables]}
                                    for s in sections]}, indent=2) + "\n")
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
