"""``paramcad train`` and ``paramcad generate``: thin layers over ``paramcad.generate``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["register"]

_PARAM_FLAGS = (
    ("length", "mm"),
    ("curvature", "mm^-1"),
    ("thickness", "mm"),
    ("symmetry", "0-1"),
    ("volume", "cm^3"),
    ("local_thickness", "mm"),
)


def _cmd_train(args: argparse.Namespace) -> int:
    from paramcad.generate.train import TrainConfig, train, with_overrides

    if args.config:
        base = TrainConfig.from_dict({**json.loads(Path(args.config).read_text()), "data": args.data,
                                      "out": args.out})
    else:
        base = TrainConfig(data=args.data, out=args.out)
    cfg = with_overrides(base, max_steps=args.max_steps, batch_size=args.batch_size, points=args.points,
                         lr=args.lr, seed=args.seed, num_threads=args.threads,
                         time_limit_s=None if args.time_limit is None else args.time_limit * 60.0,
                         val_every=args.val_every, checkpoint_every=args.checkpoint_every,
                         init_from=args.init_from, warmup_steps=args.warmup_steps,
                         input_perturbation=args.input_perturbation, loss_weighting=args.loss_weighting,
                         max_loss_weight=args.max_loss_weight)
    r = train(cfg, progress=not args.quiet, allow_changes=frozenset(args.allow_change or ()))
    print(json.dumps({"steps": r.steps, "checkpoint": str(r.checkpoint), "history": str(r.history),
                      "seconds": round(r.seconds, 1), "stopped_early": r.stopped_early}))
    return 0


def _spec_from_args(args: argparse.Namespace):
    from paramcad.spec import DesignSpec

    values = {name: getattr(args, name) for name, _ in _PARAM_FLAGS if getattr(args, name) is not None}
    labels = [s.strip() for s in (args.labels or "").split(",") if s.strip()]
    if args.text:
        parsed = DesignSpec.parse(args.text)
        unplaced = getattr(parsed, "unplaced", ())
        if unplaced:
            print(f"paramcad: note: could not place {list(unplaced)} from the text", file=sys.stderr)
        values = {**{k: v for k, v in parsed.params.as_dict().items() if v is not None}, **values}
        labels = list(dict.fromkeys([*parsed.labels, *labels]))
        category = args.category or parsed.category
    else:
        category = args.category
    if category is None and not values and not labels:
        return None
    return DesignSpec(category, labels=labels, **values)


def _correction_weights(text: str) -> tuple[float, ...]:
    """``--correction-weights`` value: six comma-separated numbers."""
    try:
        w = tuple(float(v) for v in text.split(","))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"need 6 comma-separated numbers, got {text!r}") from e
    if len(w) != 6:
        raise argparse.ArgumentTypeError(f"need 6 comma-separated numbers (length, curvature, thickness, "
                                         f"symmetry, volume, local thickness), got {len(w)}")
    return w


def _cmd_generate(args: argparse.Namespace) -> int:
    from paramcad.generate.generator import STRONG_CORRECTION, generate
    from paramcad.io import write_point_cloud
    from paramcad.io.atomic import write_json_atomic
    from paramcad.viz import plot_points

    spec = _spec_from_args(args)
    sampler = {} if args.condition_t_max is None else {
        "condition_t_max": None if args.condition_t_max < 0 else args.condition_t_max}
    if args.length_box is not None:
        sampler["length_box"] = None if args.length_box == 0 else args.length_box
    if args.plane_refresh is not None:
        sampler["plane_refresh"] = None if args.plane_refresh == 0 else args.plane_refresh
    eta, weights = args.eta, args.correction_weights
    if args.strong_correction:
        eta = STRONG_CORRECTION["eta_correction"] if eta is None else eta
        weights = STRONG_CORRECTION["correction_weights"] if weights is None else weights
    result = generate(spec, n=args.n, points=args.points, steps=args.steps, seed=args.seed,
                      guidance_scale=args.guidance, correction=not args.no_correction,
                      eta_correction=1e-3 if eta is None else eta, correction_weights=weights,
                      correction_steps=args.correction_steps,
                      checkpoint=args.checkpoint, num_threads=args.threads,
                      correction_max_step=args.correction_max_step, ddim_eta=args.ddim_eta, **sampler)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = result.as_dict()
    for i, cloud in enumerate(result.points):
        stem = out / f"{args.prefix}_{i:03d}"
        files = {}
        for fmt in args.format:
            files[fmt] = str(write_point_cloud(stem.with_suffix(f".{fmt}"), cloud))
        if not args.no_png:
            dev = summary["samples"][i]["deviation"]
            title = "  ".join(f"{k} {v:.3g}" for k, v in summary["samples"][i]["measured"].items()
                              if v is not None and k in ("length", "thickness", "volume"))
            files["png"] = str(plot_points(cloud, stem.with_suffix(".png"),
                                           title=f"sample {i}: {title}" + (" (deviation in JSON)" if dev else "")))
        summary["samples"][i]["files"] = files
    write_json_atomic(out / f"{args.prefix}.json", summary)
    for s in summary["samples"]:
        dev = ", ".join(f"{k} {v:.3g}" for k, v in s["deviation"].items() if v is not None)
        print(f"sample {s['index']}: {s['points']} points" + (f"; |g - c|: {dev}" if dev else ""))
    print(f"wrote {len(result)} cloud(s) and {args.prefix}.json to {out} in {result.seconds:.1f} s")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("train", help="train (or resume) the conditional denoiser on a dataset")
    s.add_argument("--data", required=True, help="dataset directory (paramcad dataset build)")
    s.add_argument("--out", required=True, help="run directory (state, history, curves.png, ema/)")
    s.add_argument("--config", help="TrainConfig JSON (fields of paramcad.generate.train.TrainConfig)")
    s.add_argument("--max-steps", type=int)
    s.add_argument("--batch-size", type=int)
    s.add_argument("--points", type=int, help="points per cloud per step")
    s.add_argument("--lr", type=float)
    s.add_argument("--warmup-steps", type=int)
    s.add_argument("--init-from", metavar="DIR",
                   help="checkpoint folder whose weights start this run (fine-tuning; ignored on resume)")
    s.add_argument("--input-perturbation", type=float, metavar="GAMMA",
                   help="DDPM-IP: train on x_t built from eps + GAMMA xi (Ning et al. 2023 use 0.1; default 0)")
    s.add_argument("--loss-weighting", choices=("eps", "v"),
                   help="eps: plain noise MSE (the paper, default); v: weighted by 1/alpha_bar (velocity MSE)")
    s.add_argument("--max-loss-weight", type=float, metavar="W", help="cap of the v weighting (default 1000)")
    s.add_argument("--seed", type=int)
    s.add_argument("--threads", type=int, help="torch CPU threads per process")
    s.add_argument("--time-limit", type=float, help="minutes; checkpoint and stop after this")
    s.add_argument("--val-every", type=int)
    s.add_argument("--checkpoint-every", type=int)
    s.add_argument("--allow-change", action="append", metavar="FIELD",
                   help="on resume, accept a different value of this TrainConfig field (repeatable)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_train)

    s = sub.add_parser("generate", help="generate point clouds of a requested part (shipped model)")
    s.add_argument("--category", choices=("electronics", "appliance", "vehicle"))
    for name, unit in _PARAM_FLAGS:
        s.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, help=unit)
    s.add_argument("--labels", help='comma-separated labels, e.g. "symmetrical structure,streamlined"')
    s.add_argument("--text", help="a design sentence, parsed by DesignSpec.parse (flags win)")
    s.add_argument("-n", type=int, default=1, help="number of clouds")
    s.add_argument("--points", type=int, default=2048, help="points per cloud (1,000-25,000)")
    s.add_argument("--steps", type=int, default=200, help="DDIM steps")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--guidance", type=float, default=1.0, help="classifier-free guidance scale")
    s.add_argument("--no-correction", action="store_true", help="switch off the Formula 10 correction")
    s.add_argument("--eta", type=float, help="Formula 10 step size (default 1e-3, the paper)")
    s.add_argument("--correction-weights", type=_correction_weights, metavar="W,W,W,W,W,W",
                   help="weights of the six L_cons terms in Formula 10 (length, curvature, thickness, "
                        "symmetry, volume, local thickness; default all 1, the paper)")
    s.add_argument("--strong-correction", action="store_true",
                   help="the measured stronger correction, paramcad.generate.generator.STRONG_CORRECTION "
                        "(eta and weights; --eta and --correction-weights win where given)")
    s.add_argument("--correction-steps", type=int, help="correct only the last k steps (default: every step)")
    s.add_argument("--correction-max-step", type=float, default=0.005,
                   help="trust region: most a point moves in one correction, model units (0.005 = 0.5 mm)")
    s.add_argument("--ddim-eta", type=float, default=0.0,
                   help="DDIM stochasticity: 0 deterministic (the paper), 1 DDPM-like fresh noise every step")
    s.add_argument("--condition-t-max", type=int, metavar="T",
                   help="the network sees the condition only at timesteps t <= T (default: "
                        "paramcad.generate.generator.CONDITION_T_MAX, 600); -1: at every step (the paper)")
    s.add_argument("--length-box", type=float, metavar="M",
                   help="with --length L, hold x0_hat inside the cube of side M x L at every step (default: "
                        "paramcad.generate.generator.LENGTH_BOX_MARGIN, 1.05); 0: no box (the paper)")
    s.add_argument("--plane-refresh", type=int, metavar="K",
                   help="Formula 10's g tracks its mirror plane between steps and searches it in full every K "
                        "steps (default: paramcad.generate.generator.PLANE_REFRESH, 10); 0: every step (the paper)")
    s.add_argument("--checkpoint", help="checkpoint folder (default: the shipped model)")
    s.add_argument("--threads", type=int)
    s.add_argument("--format", nargs="+", choices=("ply", "npz"), default=["ply", "npz"])
    s.add_argument("--no-png", action="store_true")
    s.add_argument("--prefix", default="generated")
    s.add_argument("-o", "--out", default="out/generated")
    s.set_defaults(func=_cmd_generate)
