"""Summary of a bench/gpu_model.sh run: each target of the fast-path issue against the
measured ratio, from the JSON files the run left in its output folder.

    python bench/gpu_summary.py OUT_DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple


def _load(path: Path) -> Optional[dict]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _index(rows: List[dict]) -> Dict[tuple, dict]:
    return {
        (r["impl"], r.get("variant", ""), r["precision"], r["mode"], r["batch"], r["width"],
         r["height"]): r
        for r in rows
        if r["status"] == "ok"
    }


def _targets(rows: Dict[tuple, dict]) -> List[Tuple[str, Optional[float], float, str]]:
    """(what, measured ratio, bound, detail) for every target the rows can answer."""
    out = []

    def ratio(a, b, key="median_ms"):
        ra, rb = rows.get(a), rows.get(b)
        if ra is None or rb is None or not rb[key] or ra[key] is None:
            return None, "missing rows"
        return ra[key] / rb[key], f"{ra[key]:.1f} / {rb[key]:.1f}"

    train = ("train", 8, 512, 256)
    for what, a, b, bound, key in [
        ("train B8 bf16 / ref fp32", ("fused", "", "bf16"), ("reference", "", "fp32"), 1 / 6,
         "median_ms"),
        ("train B8 bf16 / ref bf16", ("fused", "", "bf16"), ("reference", "", "bf16"), 1 / 5,
         "median_ms"),
        ("train B8 fp32 / ref fp32", ("fused", "", "fp32"), ("reference", "", "fp32"), 1 / 3,
         "median_ms"),
        ("train B8 fp32 memory / ref", ("fused", "", "fp32"), ("reference", "", "fp32"), 1 / 2,
         "peak_mem_mib"),
        ("train B8 bf16 memory / ref", ("fused", "", "bf16"), ("reference", "", "bf16"), 1 / 2,
         "peak_mem_mib"),
        ("train B8 fp32 checkpoint memory / ref", ("fused", "checkpoint", "fp32"),
         ("reference", "", "fp32"), 1 / 4, "peak_mem_mib"),
        ("train B8 bf16 checkpoint memory / ref", ("fused", "checkpoint", "bf16"),
         ("reference", "", "bf16"), 1 / 4, "peak_mem_mib"),
        ("train B8 fp32 checkpoint time / default", ("fused", "checkpoint", "fp32"),
         ("fused", "", "fp32"), 1.3, "median_ms"),
        ("train B8 bf16 checkpoint time / default", ("fused", "checkpoint", "bf16"),
         ("fused", "", "bf16"), 1.3, "median_ms"),
    ]:
        value, detail = ratio((*a, *train), (*b, *train), key)
        out.append((what, value, bound, detail))
    for w, h in ((960, 512), (1248, 384)):
        infer = ("infer", 1, w, h)
        for variant in ("", "cudagraph", "compile"):
            tag = f" [{variant}]" if variant else ""
            for prec, bound in (("bf16", 1 / 8), ("fp32", 1 / 4)):
                value, detail = ratio(("fused", variant, prec, *infer),
                                      ("reference", "", "fp32", *infer))
                if variant and value is None:
                    continue
                out.append((f"infer {w}x{h} {prec}{tag} / ref fp32", value, bound, detail))
    return out


def main(argv: List[str]) -> int:
    out_dir = Path(argv[1] if len(argv) > 1 else ".")
    rows: Dict[tuple, dict] = {}
    for name in ("model.json", "model_compile.json"):
        data = _load(out_dir / name)
        if data:
            rows.update({k: v for k, v in _index(data["results"]).items()
                         if name == "model.json" or k[1] == "compile"})
    if not rows:
        print(f"no bench_model results in {out_dir}")
        return 1
    print(f"{'target':44} {'measured':>9} {'bound':>7}  ok  (ms or MiB)")
    for what, value, bound, detail in _targets(rows):
        ok = "-" if value is None else ("yes" if value <= bound else "NO")
        shown = "-" if value is None else f"{value:.3f}"
        print(f"{what:44} {shown:>9} {bound:7.3f}  {ok:3} ({detail})")
    for r in rows.values():
        if r.get("variant") == "compile":
            print(f"compile: {r['precision']} {r['mode']} {r['width']}x{r['height']} first call "
                  f"{r['first_s']:.1f} s")
    train = _load(out_dir / "train.json")
    settings = (train or {}).get("settings", {})
    for run in (train or {}).get("runs", []):
        print(f"gwcnet train ({run.get('impl')}, B{settings.get('batch_size')} "
              f"{settings.get('amp')} {settings.get('crop')}): {run.get('steps_per_s')} steps/s, "
              f"peak {run.get('peak_gib')} GiB, status {run.get('status')}")
    demo = _load(out_dir / "demo.json")
    if demo:
        res = ", ".join(f"{k} {v['median_s'] * 1e3:.1f} ms" for k, v in demo["results"].items())
        print(f"demo pair: {res}; numerics {demo['numerics']}")
    prof = _load(out_dir / "profile.json")
    for r in (prof or {}).get("results", []):
        fams = ", ".join(f"{k} {v['ms']:.1f}" for k, v in r["families"].items()
                         if v["ms"] >= 0.05)
        print(f"profile {r['path']:7} {r['mode']} {r['precision']}: {r['total_ms']:.1f} ms ({fams})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
