"""Stage `labelme_to_coco`: LabelMe annotations → COCO train/val JSON for a segmenter.

    python -m src.stages.labelme_to_coco --dataset coco_modules --input data/capture/poses --out data/coco/modules
"""

from __future__ import annotations

import argparse
import sys

from src.config import load_params
from src.data.coco import LabelMeError, convert


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True, help="the params.yaml section with labels/ignore/split")
    ap.add_argument("--input", required=True, help="folder of LabelMe JSON files and their images")
    ap.add_argument("--out", required=True, help="folder for train.json and val.json")
    ap.add_argument("--params", default="params.yaml")
    args = ap.parse_args(argv)
    p = load_params(args.dataset, args.params)
    try:
        counts = convert(args.input, args.out, p["labels"], p.get("ignore", []),
                         float(p["val_fraction"]), int(p["seed"]))
    except LabelMeError as e:
        print(f"labelme_to_coco: {e}", file=sys.stderr)
        return 1
    print(f"labelme_to_coco: {args.out}: {counts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
