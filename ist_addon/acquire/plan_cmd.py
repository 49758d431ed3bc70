"""Write a capture plan: light/view directions densified around the specular and back-scatter lobes.

`python -m ist_addon plan --views N --lights M --out plan.json [--max-zenith DEG
--seed S --plot coverage.png]`. The schema is in ist_addon/acquire/plan.py.
"""

from pathlib import Path

from .plan import load_plan, make_plan, plot_coverage, save_plan


def add_arguments(p):
    p.add_argument("--views", type=int, required=True, help="number of camera directions")
    p.add_argument("--lights", type=int, required=True, help="light directions per view")
    p.add_argument("--out", type=Path, required=True, help="plan file to write (JSON)")
    p.add_argument("--max-zenith", type=float, default=75.0, metavar="DEG",
                   help="no light or camera beyond this zenith angle (default 75)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--dense-fraction", type=float, default=0.5,
                   help="share of each view's lights placed in the mirror and back-scatter "
                        "lobes (default 0.5)")
    p.add_argument("--lobe", type=float, default=20.0, metavar="DEG",
                   help="half-angle of the densified lobes (default 20)")
    p.add_argument("--min-separation", type=float, default=5.0, metavar="DEG",
                   help="smallest angle between light and camera (default 5)")
    p.add_argument("--plot", type=Path, help="also write a coverage plot (PNG)")
    p.add_argument("--force", action="store_true", help="replace an existing, different --out")


def run(args):
    obj = make_plan(args.views, args.lights, args.max_zenith, args.seed, args.dense_fraction,
                    args.lobe, args.min_separation)
    save_plan(obj, args.out, force=args.force)
    plan = load_plan(args.out)
    print(f"{args.out}: {len(plan)} shots ({args.views} views x {args.lights} lights), "
          f"sha256 {plan.sha256[:12]}")
    if args.plot:
        plot_coverage(plan, args.plot, lobe_deg=args.lobe)
        print(f"{args.plot}: coverage plot")
    return 0
