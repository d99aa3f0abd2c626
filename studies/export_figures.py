"""Run a study (cached) and export its report figures as PNG files.

The paper's figures come from the same machinery as everything else: the study
runner computes (or takes from its cache) every trajectory, and the report's
figure builders draw them. This script only saves those figures one by one:

    python studies/export_figures.py                 # the shipped paper study -> reports/figures/paper_*.png
    python studies/export_figures.py noise           # a shipped study by name -> reports/figures/noise_*.png
    python studies/export_figures.py STUDY.toml --out DIR --figures FIGDIR

Paths are relative to the current folder.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def export(study_name: str, out: Path | None, figures_dir: Path) -> list[Path]:
    """Run a study (a file or a shipped study's name) into ``out`` (default ``reports/<study as typed>``)
    and save its figures."""
    from gustctl.plotting import save, use_agg

    use_agg()
    from gustctl.report.figures import build_figures
    from gustctl.report.results import load_results
    from gustctl.study import default_out_dir, find_study, run_study

    spec = find_study(study_name)
    out = out or default_out_dir(spec, as_typed=study_name)
    result = run_study(spec, out)
    if not result.ok:
        print(f"warning: {len(result.failures)} case(s) failed; see {out / 'results.json'}")
    written = []
    for block in build_figures(load_results(out)):
        if block.figure is None:
            print(f"skipped {block.key}: {'; '.join(block.notes)}")
            continue
        # "versus:u_max" -> "versus-u_max": a colon is no part of a portable file name
        path = figures_dir / f"{spec.name}_{block.key.replace(':', '-')}.png"
        save(block.figure, path)
        written.append(path)
        print(f"wrote {path}  ({block.title})")
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", nargs="?", default="paper", help="a study file or a shipped study's name")
    ap.add_argument("--out", type=Path, help="results directory (default: reports/STUDY, the study as typed)")
    ap.add_argument("--figures", type=Path, default=Path("reports") / "figures", help="where the PNGs go")
    args = ap.parse_args()
    args.figures.mkdir(parents=True, exist_ok=True)
    export(args.study, args.out, args.figures)


if __name__ == "__main__":
    main()
