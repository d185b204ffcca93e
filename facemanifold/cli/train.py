"""``facemanifold train``: learn the eight expression manifolds from render folders."""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="learn the eight expression manifolds (prints Table 1)",
                       description="Learn one 1-D manifold per expression from render folders "
                       "(the expression of a sequence is its ground truth's dominant activation) "
                       "and write the model file.")
    p.add_argument("render_dirs", type=Path, nargs="+", metavar="RENDER_DIR")
    p.add_argument("--out", type=Path, required=True, help="model file to write (.npz)")
    p.add_argument("--source", choices=("groundtruth", "tracked"), default="groundtruth",
                   help="rendered 3-D ground truth, or the tracker's back-projected landmarks "
                   "(track.csv in the render folder)")
    p.add_argument("--sigma", type=float, default=None, help="Tensor Voting scale, mm (default: engine rule)")
    p.add_argument("--fit-noise-mm", type=float, default=0.5,
                   help="perturbation of the training samples for the mixture's Sigma (default: %(default)s)")
    p.add_argument("--components", type=int, default=3, help="mixture components per manifold")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from facemanifold import __version__
    from facemanifold.evaluation.dimensionality import format_table1, table1_rows
    from facemanifold.manifold.data import load_sequences, training_samples
    from facemanifold.manifold.model import ExpressionModel

    seqs = load_sequences(args.render_dirs, args.source)
    samples, prov = training_samples(seqs)
    for v in prov.values():
        for item in v:
            item["path"] = str(Path(item["path"]).resolve())
    t0 = time.perf_counter()
    model = ExpressionModel(sigma=args.sigma, fit_noise_mm=args.fit_noise_mm,
                            n_components=args.components, seed=args.seed)
    model.fit(samples, S0=seqs[0].S0, projection=seqs[0].projection, provenance={
        "source": args.source, "sequences": prov, "facemanifold_version": __version__,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    })
    seconds = time.perf_counter() - t0
    model.provenance_["training_seconds"] = round(seconds, 3)
    model.save(args.out)
    print(format_table1(table1_rows(model)))
    print(f"trained 8 manifolds on {sum(len(x) for x in samples.values())} frames in {seconds:.1f} s; "
          f"model written to {args.out}")
    return 0
