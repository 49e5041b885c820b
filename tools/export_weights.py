"""Turn a checkpoint of ``gwcnet train`` into the pretrained weights that ship with gwcnet.

When to use it: once a training run has produced weights that should ship (the default ones
that ``gwcnet demo``/``predict``/``evaluate`` and :func:`gwcnet.load_pretrained` use without
``--loadckpt``), to replace the shipped ones, or to register another name.  Not needed to use
a checkpoint of your own: ``--loadckpt`` and :func:`gwcnet.load_model` read it directly.

It writes ``NAME.fp16.ckpt`` beside the registry (default ``gwcnet/weights/``): the weights in
float16 (14 MB for GwcNet-gc), in the project's checkpoint format, without the optimizer and
other training state; it refuses a file over 16 MiB, or a weight that float16 cannot hold.  It
scores the float16 weights as users will load them, on the Motorcycle pair (full size; OpenCV
SGBM beside it where installed) and on the training run's synthetic validation scenes, writes
the registry entry: file, SHA-256, size and the model card (training data, recipe, the command,
steps, GPU and its time, scores), and checks that the file reloads to the model it scored.
Both files are replaced together or not at all: one that cannot be written (a full disk, a
read-only folder) ends it with one line and status 1, the shipped pair unchanged.  Commit the
two files.

    python tools/export_weights.py runs/gc/checkpoint_latest.ckpt \\
        --summary runs/gc/summary.json --motorcycle-log runs/gc/motorcycle.jsonl

``--summary`` (the run's summary.json) gives the GPU, the training wall time and its final
validation; ``--gpu-time-s`` overrides the time (e.g. the total of several resumed
runs); ``--command`` records the command line when it differs from the one rebuilt from the
checkpoint's options.  A run in several stages: export its last checkpoint, then export that
file (a copy of it) again with ``--card JSON``, whose keys (stages, total steps and GPU time,
the joined curve) replace the card's; the weights stay as they are.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from gwcnet.inference import baselines  # noqa: E402
from gwcnet.data import datasets as gdata  # noqa: E402
from gwcnet.model.checkpoint import CheckpointError, read_checkpoint, save_model  # noqa: E402
from gwcnet.inference.demo import load_motorcycle, predict_motorcycle  # noqa: E402
from gwcnet.inference.evaluate import evaluate_dataset, synthetic_config  # noqa: E402
from gwcnet.model.network import build_model, resolve_variant  # noqa: E402
from gwcnet.model.pretrained import (DEFAULT_PRETRAINED, REGISTRY_PATH,  # noqa: E402
                                     load_pretrained, read_registry, sha256_of)
from gwcnet.data.synthetic import NATURAL_IMAGES  # noqa: E402
from gwcnet.data.transforms import eval_transform, parse_size  # noqa: E402
from gwcnet.files import WriteError, atomic_write_text, temporary_path, writing  # noqa: E402

MAX_BYTES = 16 * 2 ** 20
FP16_MAX = 65504.0
# The training options that define the recipe (the rest are logging and bookkeeping).
RECIPE_KEYS = ("dataset", "model", "maxdisp", "crop", "batch_size", "accum_steps", "lr",
               "lrepochs", "epochs", "max_steps", "synthetic_size", "amp", "color_jitter",
               "asymmetric", "eraser", "scale", "seed", "impl", "base_channels", "num_groups",
               "concat_channels", "sync_bn", "loadckpt", "trainlist")


def rebuild_command(args: dict) -> str:
    """A ``gwcnet train`` command line equivalent to a checkpoint's recorded options."""
    parts = ["gwcnet", "train", "--logdir", str(args.get("logdir", "LOGDIR"))]
    for key in RECIPE_KEYS + ("datapath", "workers"):
        if key not in args or args[key] in (None, False):
            continue
        value = args[key]
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif isinstance(value, (list, tuple)):
            parts += [flag, ",".join(str(v) for v in value)]
        else:
            parts += [flag, str(value)]
    return " ".join(parts)


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10)
    except OSError:
        return None
    return out.stdout.strip() or None


def motorcycle_scores(model, device: torch.device) -> dict:
    left, right, gt = load_motorcycle()
    disp, seconds = predict_motorcycle(model.to(device), 1.0, None, (left, right))
    scores = {"pair": "skimage.data.stereo_motorcycle(), full size 741x500, pixels with finite "
                      "ground truth", "maxdisp": model.maxdisp, "amp": "none",
              "gwcnet": baselines.scores(disp, gt)}
    if baselines.opencv_available():
        scores["opencv_sgbm"] = baselines.scores(baselines.sgbm(left, right), gt)
    return scores


def synthetic_scores(model, device: torch.device, scenes: int, crop: str, seed: int) -> dict:
    """The metrics of ``gwcnet train``'s validation set (same scenes, same seed) for ``model``."""
    h, w = parse_size(crop, "crop")
    dataset = gdata.SyntheticDataset(scenes, synthetic_config(h, w, model.maxdisp),
                                     eval_transform("pad16"), seed, split="val")
    report = evaluate_dataset(model.to(device), dataset, device=device, batch_size=4)
    return {"scenes": scenes, "size": crop, "seed": seed, **report["metrics"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path, help="a checkpoint of gwcnet train (project format)")
    p.add_argument("--name", default=DEFAULT_PRETRAINED, help="registry name (default %(default)s)")
    p.add_argument("--registry", type=Path, default=REGISTRY_PATH,
                   help="registry file; the weights go beside it (default: the package's)")
    p.add_argument("--description", default=None,
                   help="one-sentence description (default: keep the entry's)")
    p.add_argument("--summary", type=Path, default=None, help="the run's summary.json")
    p.add_argument("--motorcycle-log", type=Path, default=None,
                   help="the run's bench/eval_motorcycle.py log (the curve goes in the card)")
    p.add_argument("--gpu-time-s", type=float, default=None,
                   help="GPU time of the training in seconds (default: summary's wall time)")
    p.add_argument("--command", default=None, help="the training command, if not the rebuilt one")
    p.add_argument("--card", type=Path, default=None, metavar="JSON",
                   help="a JSON object whose keys replace the model card's (a run in several "
                        "stages: its stages, total steps and GPU time, the whole curve)")
    p.add_argument("--device", default="cpu", help="where to score the export (default cpu)")
    p.add_argument("--impl", default="fused", choices=("fused", "reference"),
                   help="operators to score with (default %(default)s)")
    p.add_argument("--no-eval", action="store_true",
                   help="skip the Motorcycle and synthetic validation scores")
    p.add_argument("--synthetic-samples", type=int, default=64,
                   help="synthetic validation scenes to score (default %(default)s; 0: none)")
    a = p.parse_args(argv)

    try:
        ckpt = read_checkpoint(a.checkpoint, map_location="cpu")  # refuses NaN/inf weights
    except (FileNotFoundError, CheckpointError) as exc:
        p.error(str(exc))
    if ckpt.source_format != "gwcnet":
        p.error(f"{a.checkpoint} is an authors' checkpoint; export a gwcnet-format one (gwcnet "
                f"train writes them)")
    registry = read_registry(a.registry)
    # Check the weights fit the model they claim, and fit float16, before writing anything.
    variant = resolve_variant(ckpt.name, **ckpt.variant)
    model = build_model(ckpt.name, ckpt.maxdisp, "reference", **variant)
    model.load_state_dict(ckpt.state_dict, strict=True)
    for key, value in ckpt.state_dict.items():
        if value.is_floating_point() and float(value.abs().max()) > FP16_MAX:
            p.error(f"{a.checkpoint}: {key} reaches {float(value.abs().max()):g}, beyond "
                    f"float16 ({FP16_MAX:g})")
    model.half()
    # What users will get: the float16 values in a float32 model.
    expected = build_model(ckpt.name, ckpt.maxdisp, a.impl, **variant)
    expected.load_state_dict(model.state_dict(), strict=True)
    expected.eval()

    # A training checkpoint records its options; an exported file (re-exported to amend its
    # card) records the recipe they came from.
    args = ckpt.extra.get("args") or ckpt.extra.get("card", {}).get("recipe", {})
    card_override = {}
    if a.card is not None:
        try:
            card_override = json.loads(a.card.read_text())
        except (OSError, ValueError) as exc:
            p.error(f"--card {a.card}: not a readable JSON file ({exc})")
        if not isinstance(card_override, dict):
            p.error(f"--card {a.card}: expected a JSON object, got {type(card_override).__name__}")
    summary = json.loads(a.summary.read_text()) if a.summary else {}
    curve = ([json.loads(line) for line in a.motorcycle_log.read_text().splitlines()
              if line.strip()] if a.motorcycle_log else [])
    dataset = args.get("dataset", "unknown")
    metrics = {"validation_at_the_end_of_training": summary.get("validation")}
    if not a.no_eval:
        device = torch.device(a.device)
        metrics["motorcycle"] = motorcycle_scores(expected, device)
        m = metrics["motorcycle"]["gwcnet"]
        print(f"Motorcycle (float16 weights): EPE {m['epe']:.3f} px  bad-2.0 "
              f"{100 * m['bad2']:.2f}%")
        if a.synthetic_samples > 0:
            metrics["synthetic_validation"] = synthetic_scores(
                expected, device, a.synthetic_samples, args.get("crop", "256x512"),
                args.get("seed", 1))
            m = metrics["synthetic_validation"]
            print(f"synthetic validation ({m['scenes']} scenes {m['size']}): EPE "
                  f"{m['epe']:.3f} px  D1 {100 * m['d1']:.2f}%")
    card = {
        "model": ckpt.name, "maxdisp": ckpt.maxdisp, "variant": ckpt.variant,
        "parameters": sum(t.numel() for t in model.parameters()),
        "stored_dtype": "float16", "loaded_dtype": "float32",
        "data": (f"gwcnet.data.synthetic procedural pairs rendered on the fly at the crop size "
                 f"(disparities up to 0.75 x maxdisp), textures from scikit-image's photographs "
                 f"{', '.join(NATURAL_IMAGES)}; no real stereo data" if dataset == "synthetic"
                 else f"{dataset} ({args.get('trainlist') or 'default list'})"),
        "recipe": {k: args[k] for k in RECIPE_KEYS if k in args},
        "command": a.command or rebuild_command(args),
        "steps": ckpt.step, "epochs": ckpt.extra.get("epoch"),
        "gpu": summary.get("device"),
        "gpu_time_s": a.gpu_time_s if a.gpu_time_s is not None else summary.get("wall_time_s"),
        "metrics": metrics,
        "motorcycle_during_training": [{"step": r["step"], "epe": r["epe"], "bad2": r["bad2"]}
                                       for r in curve],
        "source_checkpoint": {"file": a.checkpoint.name, "sha256": sha256_of(a.checkpoint)},
        "gwcnet_commit": git_commit(),
        "exported": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    card.update(card_override)

    out = a.registry.parent / f"{a.name}.fp16.ckpt"
    try:
        entry = register(model, expected, ckpt.step, card, out, a, registry, p)
    except WriteError as exc:
        # A full disk, a quota, a read-only package folder: the shipped files are as they were.
        print(f"export_weights: error: {exc}; {out.name} and {a.registry.name} are unchanged",
              file=sys.stderr)
        return 1
    print(f"wrote {out} ({entry['bytes'] / 2 ** 20:.1f} MiB, sha256 {entry['sha256'][:16]}...) "
          f"and the entry {a.name!r} of {a.registry}")
    return 0


@contextlib.contextmanager
def _named(path: Path) -> Iterator[None]:
    """A WriteError of the staged copy of ``path`` as one of ``path``, the file the user
    knows."""
    try:
        yield
    except WriteError as exc:
        raise WriteError(path, exc) from exc


def register(model, expected, step, card: dict, out: Path, a: argparse.Namespace,
             registry: dict, p: argparse.ArgumentParser) -> dict:
    """Write the float16 ``model`` to ``out`` and its entry into the registry ``a.registry``,
    both or neither; returns the entry.

    Every file is written under a temporary name first (where a full disk or a read-only
    folder shows), the new weights are renamed into place with the old ones kept aside, and
    if reloading them through the new entry fails they go back: the registry never names a
    file whose digest is not its own.

    Raises:
        WriteError: a file could not be written; nothing shipped has changed.
    """
    staged, new_registry, old_weights = (temporary_path(out), temporary_path(a.registry),
                                         temporary_path(out))
    try:
        with _named(out):
            save_model(model, staged, step=step,
                       extra={"kind": "gwcnet-pretrained", "name": a.name, "card": card})
        size = staged.stat().st_size
        if size > MAX_BYTES:
            p.error(f"the float16 weights take {size} bytes, over the {MAX_BYTES} allowed for "
                    f"package data")
        entry = dict(registry["models"].get(a.name, {}))
        entry.update({"description": a.description or entry.get("description", ""),
                      "file": out.name, "sha256": sha256_of(staged), "bytes": size,
                      "card": card})
        registry["models"][a.name] = entry
        with _named(a.registry):
            atomic_write_text(new_registry, json.dumps(registry, indent=2) + "\n")
        with writing(out):
            if out.exists():
                os.link(out, old_weights)  # a second name for the old weights, no copy
            os.replace(staged, out)
        try:
            # Reload as users will, through the new entry before it replaces the old one:
            # the same float32 values as the model just scored (which may sit on the scoring
            # device).
            shipped = load_pretrained(a.name, impl="reference", map_location="cpu",
                                      registry=new_registry)
            for (key, x), y in zip(shipped.state_dict().items(),
                                   expected.state_dict().values()):
                if x.dtype != y.dtype or not torch.equal(x, y.cpu()):
                    raise SystemExit(f"export_weights: {out} reloads {key} differently "
                                     f"({x.dtype} vs {y.dtype}); the registry is left as it "
                                     f"was")
            with writing(a.registry):
                os.replace(new_registry, a.registry)
        except BaseException:
            if old_weights.exists():
                os.replace(old_weights, out)
            else:
                with contextlib.suppress(OSError):  # the first error is the one to report
                    out.unlink(missing_ok=True)
            raise
    finally:
        for tmp in (staged, new_registry, old_weights):
            # A read-only folder refuses even to unlink what is not there.
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
    return entry


if __name__ == "__main__":
    sys.exit(main())
