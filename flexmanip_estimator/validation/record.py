"""The committed validation record, ``docs/validation.md``, and the README's results table, both generated.

``make validate`` (held-out half + static, then the bundled bags) and ``make validate-dev`` (development
half + static) each rewrite their own section of ``docs/validation.md``, between
``<!-- validation:<section>:begin -->`` and ``<!-- validation:<section>:end -->``, with the commit and
date the run measured. Each section opens with a headline table (``<!-- headline -->`` above it);
the README's results table is the held-out and the bundled bags' headline rows, copied by
:func:`with_readme_results` (``test/package/test_readme.py`` checks the copy). Nothing in these blocks is
edited by hand::

    python -m flexmanip_estimator.validation.record json out/validate_heldout.json [--doc docs/validation.md]
    python -m flexmanip_estimator.validation.record bags [--commit C]      # replays bags/*, writes "bags"
    python -m flexmanip_estimator.validation.record readme [README.md]     # the README's table from the doc
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "validation.md"
README = ROOT / "README.md"
BAGS = ("gentle", "vigorous", "occluded_noisy")
HEADLINE = "<!-- headline -->"
HEAD = ("| recordings | estimator | RMSE x / y / z | abs(mean) x / y / z | max abs x / y / z | lag ms | "
        "estimates / input | passing |\n|---|---|---|---|---|---|---|---|")
VARIANT_NAMES = {"model": "shipped model", "paper": "paper's model", "naive": "naive rigid body"}


def provenance(commit: str | None) -> dict[str, Any]:
    """Commit and UTC date of a run, for its JSON.

    The commit comes from the caller (the Makefile passes ``git describe --always --dirty``): the
    package starts no process but the node (test/package/test_robust_security.py).
    """
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return {"commit": commit or "unknown", "measured_at": now}


# ------------------------------------------------------------------------------------------------ sections
def _markers(section: str) -> tuple[str, str]:
    return f"<!-- validation:{section}:begin -->", f"<!-- validation:{section}:end -->"


def section_of(doc: str, section: str) -> str:
    """The generated text of ``section`` in ``doc`` (KeyError when its markers are missing)."""
    begin, end = _markers(section)
    i, j = doc.find(begin), doc.find(end)
    if i < 0 or j < i:
        raise KeyError(f"no {begin} ... {end} in the document")
    return doc[i + len(begin):j].strip("\n")


def with_section(doc: str, section: str, body: str) -> str:
    """``doc`` with ``section``'s generated text replaced by ``body``."""
    begin, end = _markers(section)
    section_of(doc, section)  # both markers present
    i, j = doc.index(begin) + len(begin), doc.index(end)
    return doc[:i] + "\n" + body.strip("\n") + "\n" + doc[j:]


def headline_rows(body: str) -> list[str]:
    """The body rows of the table below ``<!-- headline -->`` in a section's text."""
    lines = body.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.strip() == HEADLINE)
    rows = []
    for ln in lines[k + 3:]:       # past the marker, the header and the separator
        if not ln.startswith("|"):
            break
        rows.append(ln)
    return rows


def with_readme_results(readme: str, doc: str) -> str:
    """``readme`` with its results table (``<!-- results:begin/end -->``) rebuilt from ``doc``'s headlines."""
    rows = headline_rows(section_of(doc, "heldout"))
    if _markers("heavy")[0] in doc:  # the heavy sub-family (issue 21), when recorded
        rows += headline_rows(section_of(doc, "heavy"))
    rows += headline_rows(section_of(doc, "bags"))
    begin, end = "<!-- results:begin -->", "<!-- results:end -->"
    i, j = readme.find(begin), readme.find(end)
    if i < 0 or j < i:
        raise KeyError(f"no {begin} ... {end} in the README")
    return readme[:i + len(begin)] + "\n" + HEAD + "\n" + "\n".join(rows) + "\n" + readme[j:]


# ------------------------------------------------------------------------------------------------ formatting
def _nan(x: Any) -> Any:
    """JSON null back to NaN, recursively (score's tables expect floats)."""
    if x is None:
        return math.nan
    if isinstance(x, list):
        return [_nan(v) for v in x]
    if isinstance(x, dict):
        return {k: (v if k in ("pass", "error", "t_max_s", "lag_ms") else _nan(v)) for k, v in x.items()}
    return x


def _mn(x: float, digits: int = 1) -> str:
    """N as mN; no decimals from 100 mN on (they would only be noise)."""
    if x is None or not math.isfinite(x):
        return "inf" if x is not None and math.isinf(x) else "-"
    return f"{1e3 * x:.{digits if abs(x) < 0.1 else 0}f}"


def _tri(d: Mapping[str, Any], key: str, digits: int = 1) -> str:
    med = " / ".join(_mn(d[f"{key}_{ax}"]["median"], digits) for ax in "xyz")
    worst = " / ".join(_mn(d[f"{key}_{ax}"]["worst"], digits) for ax in "xyz")
    return f"{med} (worst {worst})"


def family_headline(records: Sequence[Mapping[str, Any]], variants: Sequence[str], label: str) -> list[str]:
    """One row per variant: median (worst) over the family recordings, mN."""
    from flexmanip_estimator.validation import score

    fam = [r for r in records if r.get("set") != "static"]
    rows = []
    for v in variants:
        d = score.distribution(fam, v)
        if not d:
            continue
        lag = d.get("lag_ms")
        lag_s = "-" if lag is None else f"{lag['median']:.0f} (worst {lag['worst']:.0f})"
        cov = d["coverage"]
        rows.append(f"| {label} ({len(fam)}), median (worst) | {VARIANT_NAMES.get(v, v)} | {_tri(d, 'rmse')} | "
                    f"{_tri(d, 'abs_mean')} | {_tri(d, 'max', 0)} | {lag_s} | "
                    f"{cov['median']:.4f} (worst {cov['worst']:.4f}) | {d['passed']['n']} / {len(fam)} |")
    return rows


def section_name(sets: Sequence[str]) -> str | None:
    """The record's section of a validation run of ``sets``: heldout, dev, heavy (the heavy sub-family) or None."""
    if "heldout" in sets:
        return "heldout"
    if "dev" in sets:
        return "dev"
    if any(x.startswith("heavy") for x in sets):
        return "heavy"
    return None


def family_section(run: Mapping[str, Any]) -> str:
    """The Markdown of one half from its validation JSON (``python -m flexmanip_estimator.validation``)."""
    from flexmanip_estimator.validation import score

    records = [_nan(r) for r in run["records"]]
    variants = list(run["variants"])
    half = section_name(run["sets"]) or "dev"
    title = {"heldout": "Held-out half (odd indices)", "dev": "Development half (even indices)",
             "heavy": "Heavy links (60-120 g; even indices development, odd held-out)"}[half]
    fam = [r for r in records if r.get("set") != "static"]
    static = [r for r in records if r.get("set") == "static"]
    make = {"heldout": "make validate", "dev": "make validate-dev", "heavy": "make validate-heavy"}[half]
    out = [f"### {title}", "",
           f"Measured at commit `{run.get('commit', 'unknown')}` on {run.get('measured_at', 'unknown')} by `{make}` "
           f"(seed {run['seed']}, {len(fam)} recordings" + (" + static" if static else "")
           + f", {run['wall_seconds'] / 60:.0f} min"
           + (f", overrides {run['overrides']}" if run.get("overrides") else "") + "). Errors against "
           "`/truth/contact_wrench` in mN, lag in ms; median (worst) over the recordings.", "",
           HEADLINE, HEAD, *family_headline(records, variants, title.split(" (")[0].lower()), ""]
    if static:
        m = static[0]["variants"].get("model")
        if m:
            out += [f"Static recording (noise-bias test, |mean| ≤ {1e3 * score.STATIC_BIAS:.0f} mN per axis): mean "
                    + " / ".join(f"{1e3 * x:+.1f}" for x in m["mean"]) + " mN, RMSE "
                    + " / ".join(f"{1e3 * x:.0f}" for x in m["rmse"]) + " mN, "
                    + ("PASS" if m["pass"].get("bias") else "FAIL") + ".", ""]
    fails = [r["name"] for r in records if not r.get("ok")]
    out += [f"{len(records) - len(fails)} of {len(records)} recordings pass every target"
            + (f"; failing: {', '.join(fails)}." if fails else "."), ""]
    for v in variants:
        out += [f"#### Per recording: {VARIANT_NAMES.get(v, v)}", "", score.table(records, v), ""]
    return "\n".join(out)


def bags_section(commit: str | None, root: Path = ROOT) -> str:
    """Replay the bundled bags as ``make demo`` does (tare 0.5 s) and score them against their truth topic."""
    from flexmanip_estimator.params import load_params_file
    from flexmanip_estimator.replay import core
    from flexmanip_estimator.validation import score

    prov = provenance(commit)
    head = ["### Bundled bags", "",
            f"Measured at commit `{prov['commit']}` on {prov['measured_at']} by `make validate` (`flexmanip-replay "
            "bags/<name> --params bags/<name>.params.yaml`, tared over the first 0.5 s as `make demo` does; scored "
            "from the end of the tare window on). Errors against the bag's `/truth/contact_wrench` in mN; "
            "estimates per input wrench over the whole bag.", "", HEADLINE, HEAD]
    detail = ["", "| bag | estimates / inputs | RMSE x / y / z vs measured | naive RMSE x / y / z vs truth |",
              "|---|---|---|---|"]
    for name in BAGS:
        bag = root / "bags" / name
        data = core.run_replay(bag, load_params_file(root / "bags" / f"{name}.params.yaml"), tare_window_s=0.5)
        rep = core.build_report(data)
        frm = data.scored_from_ns or 0
        metrics = {}
        for v in ("model", "naive"):
            tr = data.tracks[v]
            keep = tr.stamps >= frm
            assert data.truth is not None, f"{name} has no truth topic"
            metrics[v] = score.score_track(tr.stamps[keep], tr.lam[keep], data.truth.stamps, data.truth.values,
                                           inputs=data.inputs)
        m = metrics["model"]
        lag = [x for x in m["lag_ms"] if x is not None and math.isfinite(x)]
        lag_s = f"{max(lag, key=abs):.0f}" if lag else "-"
        head.append(f"| bags/{name} | {VARIANT_NAMES['model']} | {' / '.join(_mn(x) for x in m['rmse'])} | "
                    f"{' / '.join(_mn(abs(x)) for x in m['mean'])} | {' / '.join(_mn(x, 0) for x in m['max'])} | "
                    f"{lag_s} | {data.tracks['model'].count / data.inputs:.4f} | - |")
        err = rep.get("error") or {}
        meas = " / ".join(_mn(err[ax]["rmse"]) for ax in "xyz") if err else "-"
        detail.append(f"| bags/{name} | {data.tracks['model'].count} / {data.inputs} | {meas} | "
                      f"{' / '.join(_mn(x) for x in metrics['naive']['rmse'])} |")
    return "\n".join(head + detail) + "\n"


# ------------------------------------------------------------------------------------------------ CLI
def write_section(doc_path: str | Path, section: str, body: str) -> None:
    """Rewrite one generated section of ``doc_path`` in place."""
    p = Path(doc_path)
    p.write_text(with_section(p.read_text(encoding="utf-8"), section, body), encoding="utf-8")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    ap = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation.record", description=__doc__.split(
        "\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    j = sub.add_parser("json", help="write the held-out or development section from a validation JSON")
    j.add_argument("json")
    j.add_argument("--doc", default=str(DOC))
    b = sub.add_parser("bags", help="replay bags/* and write the bundled bags' section")
    b.add_argument("--doc", default=str(DOC))
    b.add_argument("--commit", default=None)
    r = sub.add_parser("readme", help="rebuild the README's results table from the validation record")
    r.add_argument("readme", nargs="?", default=str(README))
    r.add_argument("--doc", default=str(DOC))
    a = ap.parse_args(argv)
    if a.what == "json":
        run = json.loads(Path(a.json).read_text(encoding="utf-8"))
        section = section_name(run["sets"])
        if section is None:
            print(f"record: {a.json} holds neither half (sets {run['sets']})", file=sys.stderr)
            return 2
        write_section(a.doc, section, family_section(run))
    elif a.what == "bags":
        write_section(a.doc, "bags", bags_section(a.commit))
    else:
        p = Path(a.readme)
        p.write_text(with_readme_results(p.read_text(encoding="utf-8"), Path(a.doc).read_text(encoding="utf-8")),
                     encoding="utf-8")
    print(f"record: {a.what} written", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
