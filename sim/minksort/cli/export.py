"""``minksort export coco``: the ground truth of generated sequences as a COCO
instance-segmentation dataset, for training a real detector on our plants."""

from __future__ import annotations


def _cmd_coco(args) -> int:
    from ..io.coco import export_coco

    s = export_coco(args.dataset, args.out, image_root=args.image_root, min_pixels=args.min_pixels)
    print(f"{s['images']} images, {s['annotations']} annotations from {s['sequences']} sequence(s) -> {s['out']}")
    return 0


def register_cli(subparsers) -> None:
    p = subparsers.add_parser("export", help="export datasets for other tools (coco)",
                              description="Export our datasets in other tools' formats.")
    sub = p.add_subparsers(dest="format", metavar="FORMAT", required=True)
    c = sub.add_parser(
        "coco", help="ground truth as a COCO instance-segmentation dataset (RLE masks)",
        description="One image per frame (listed by path), category tomato, one annotation per "
                    "visible fruit: RLE mask from instances.png, bbox, area, iscrowd 0, and "
                    "instance_id, visible_fraction, visible_pixels, ripeness.")
    c.add_argument("--dataset", action="append", required=True, metavar="DIR",
                   help="a sequence folder or a folder of sequences (repeat for more)")
    c.add_argument("--out", required=True, metavar="ANNOTATIONS.json")
    c.add_argument("--image-root", default=None, metavar="DIR",
                   help="file_name paths are relative to this folder (default: the folder of --out)")
    c.add_argument("--min-pixels", type=int, default=1,
                   help="leave out fruit with fewer visible pixels (default 1: every visible fruit)")
    c.set_defaults(func=_cmd_coco)
