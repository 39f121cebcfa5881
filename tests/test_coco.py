"""COCO out and in: `minksort export coco` gives back instances.png exactly through
pycocotools, and `--detector coco` on masks written from ground truth gives exactly the `gt`
detector's detections; bad results files fail naming the entry."""

import json

import numpy as np
import pytest

mask_utils = pytest.importorskip("pycocotools.mask")
# pycocotools 2.0.x on NumPy 2 warns on every decode (annToMask here); the masks are right
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")

from minksort.cli import main as cli_main  # noqa: E402
from minksort.io.coco import export_coco, frame_of_file_name, read_coco_results  # noqa: E402
from minksort.io.dataset import SequenceReader  # noqa: E402
from minksort.io.detections import load_detections  # noqa: E402
from minksort.perception.detectors import CocoDetector  # noqa: E402
from minksort.perception.localise import detect_sequence  # noqa: E402
from minksort.sim.generate import generate_dataset  # noqa: E402


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("coco-sim")
    generate_dataset(out, preset="tiny", plants=2, seed=3, progress=False)
    return out


def results_from_gt(seq, image_id=lambda n: n):
    """A detector's results file as pycocotools writes one: every GT instance, score 1."""
    r = SequenceReader(seq)
    res = []
    for n in range(1, r.num_frames + 1):
        inst = r.frame(n)["instances"]
        for lab in np.unique(inst[inst > 0]):
            rle = mask_utils.encode(np.asfortranarray(inst == lab, dtype=np.uint8))
            res.append({"image_id": image_id(n), "category_id": 1, "score": 1.0,
                        "segmentation": {"size": rle["size"], "counts": rle["counts"].decode()},
                        "bbox": mask_utils.toBbox(rle).tolist()})
    return res


def test_export_round_trips_instances_exactly(data, tmp_path):
    from pycocotools.coco import COCO

    out = tmp_path / "ann" / "annotations.json"
    s = export_coco([data], str(out))
    assert s["sequences"] == 2 and s["images"] == 12
    coco = COCO(str(out))  # the reference API reads it
    assert coco.loadCats(coco.getCatIds()) == [{"id": 1, "name": "tomato", "supercategory": "fruit"}]
    for img in coco.loadImgs(coco.getImgIds()):
        seq = data / img["sequence"]
        assert (out.parent / img["file_name"]).resolve() == (seq / "frames" / f"{img['frame']:06d}" / "rgb.png").resolve()
        r = SequenceReader(seq)
        inst = r.frame(img["frame"])["instances"]
        painted = np.zeros_like(inst)
        objs = {o["id"]: o for o in r.gt_objects()["objects"]}
        vis = {(v["frame"], v["id"]): v for v in r.gt_objects()["visibility"]}
        for a in coco.loadAnns(coco.getAnnIds(imgIds=img["id"])):
            m = coco.annToMask(a).astype(bool)
            assert not painted[m].any()  # instances do not overlap
            painted[m] = a["instance_id"]
            assert a["area"] == m.sum() == a["visible_pixels"] and a["iscrowd"] == 0
            ys, xs = np.nonzero(m)
            assert a["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
            assert a["ripeness"] == objs[a["instance_id"]]["ripeness"]
            if (img["frame"], a["instance_id"]) in vis:
                assert a["visible_fraction"] == vis[(img["frame"], a["instance_id"])]["visible_fraction"]
        np.testing.assert_array_equal(painted, inst)
    # the command line writes the same bytes; a min-pixels filter drops small fruit
    again = tmp_path / "ann" / "again.json"
    assert cli_main(["export", "coco", "--dataset", str(data / "plant-0000"), "--dataset", str(data / "plant-0001"),
                     "--out", str(again)]) == 0
    assert again.read_bytes() == out.read_bytes()
    few = export_coco([data], str(tmp_path / "few.json"), min_pixels=400)
    assert 0 < few["annotations"] < s["annotations"]


def test_coco_detector_gives_exactly_the_gt_detections(data, tmp_path):
    seq = data / "plant-0000"
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(results_from_gt(seq)))
    r = SequenceReader(seq)
    det = CocoDetector(str(pred), height=r.intrinsics["height"], width=r.intrinsics["width"], num_frames=r.num_frames)
    a = detect_sequence(str(seq), detector="gt", threshold=0.5)
    b = detect_sequence(str(seq), detector=det, threshold=0.5)
    assert len(a["frame"]) > 10
    for k in ("frame", "box", "score", "mean", "cov", "gt_id", "fit_ok", "radius"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for ca, cb in zip(a["clouds"], b["clouds"]):
        np.testing.assert_array_equal(ca, cb)
    # through the command line, with string image ids matched by file name
    named = tmp_path / "named.json"
    named.write_text(json.dumps(results_from_gt(seq, image_id=lambda n: f"img_{n:04d}.jpg")))
    outs = []
    for spec in (["--detector", "gt"], ["--detector", "coco", "--coco-json", str(named)]):
        o = tmp_path / f"{spec[1]}.npz"
        assert cli_main(["detect", "--dataset", str(seq), *spec, "--out", str(o), "--quiet"]) == 0
        outs.append(load_detections(str(o)))
    np.testing.assert_array_equal(outs[0]["mean"], outs[1]["mean"])
    assert outs[1]["meta"]["detector"] == "coco"


def test_one_results_file_for_several_sequences_and_polygons(data, tmp_path):
    ann = tmp_path / "ann.json"
    export_coco([data], str(ann))
    doc = json.loads(ann.read_text())
    # results of a detector run over the exported image list: ids of both sequences
    res = [{"image_id": a["image_id"], "category_id": 1, "segmentation": a["segmentation"], "score": 0.9}
           for a in doc["annotations"]]
    # plus one polygon (a 10 x 6 px rectangle) on the second sequence's frame 2, category 7
    img2 = next(i for i in doc["images"] if i["sequence"] == "plant-0001" and i["frame"] == 2)
    res.append({"image_id": img2["id"], "category_id": 7, "score": 0.8,
                "segmentation": [[20, 30, 30, 30, 30, 36, 20, 36]]})
    pred = tmp_path / "pred.json"
    pred.write_text(json.dumps(res))
    per_seq = {}
    for name in ("plant-0000", "plant-0001"):
        r = SequenceReader(data / name)
        det = CocoDetector(str(pred), height=120, width=160, num_frames=r.num_frames, sequence=name,
                           image_map=str(ann))
        per_seq[name] = {n: det.masks(r.frame(n)) for n in range(1, r.num_frames + 1)}
        n_gt = sum(1 for a in doc["annotations"]
                   if doc["images"][a["image_id"] - 1]["sequence"] == name)
        assert sum(len(v) for v in per_seq[name].values()) == n_gt + (name == "plant-0001")
    poly = [m for m in per_seq["plant-0001"][2] if m[1] == 0.8]
    assert len(poly) == 1 and poly[0][0].box()[2:] in ((10.0, 6.0), (11.0, 7.0))
    only_cat = CocoDetector(str(pred), height=120, width=160, num_frames=6, sequence="plant-0001",
                            image_map=str(ann), categories=[7])
    assert [len(only_cat.masks(SequenceReader(data / "plant-0001").frame(n))) for n in range(1, 7)] == [0, 1, 0, 0, 0, 0]
    with pytest.raises(ValueError, match=r"covers the sequences \['plant-0000', 'plant-0001'\], none named 'renamed'"):
        CocoDetector(str(pred), height=120, width=160, num_frames=6, sequence="renamed", image_map=str(ann))
    # no sequence named: refused, not an empty result (every entry belongs to one of the two)
    with pytest.raises(ValueError, match=r"covers the sequences \['plant-0000', 'plant-0001'\]: say which one"):
        read_coco_results(str(pred), height=120, width=160, num_frames=6, image_map=str(ann))


def test_bad_results_name_the_entry(data, tmp_path):
    seq = data / "plant-0000"
    good = results_from_gt(seq)

    def make(entries, **kw):
        p = tmp_path / "bad.json"
        p.write_text(entries if isinstance(entries, str) else json.dumps(entries))
        return CocoDetector(str(p), height=120, width=160, num_frames=6, **kw)

    with pytest.raises(ValueError, match=r"bad.json: invalid JSON"):
        make("[{")
    # what the package's JSON reader turns into a named error (json raises RecursionError on
    # deep nesting, a bare ValueError on a 5000-digit integer)
    for text in ("[" * 200_000, "[" + "1" * 5000 + "]"):
        with pytest.raises(ValueError, match=r"bad.json: invalid JSON"):
            make(text)
    with pytest.raises(ValueError, match=r"bad.json: entry 1: needs segmentation"):
        make([good[0], {"image_id": 1, "category_id": 1}])
    wrong = dict(good[2], segmentation=dict(good[2]["segmentation"], size=[240, 320]))
    with pytest.raises(ValueError, match=r"bad.json: entry 2: mask is 320x240, the image 160x120"):
        make([good[0], good[1], wrong])
    # runs covering fewer pixels than the image: pycocotools would fill the rest of the mask
    # from uninitialised memory, so they are refused (compressed and uncompressed alike)
    short = mask_utils.frPyObjects({"size": [120, 160], "counts": [5, 10]}, 120, 160)["counts"].decode()
    for counts, total in ((short, 15), ([5, 10], 15), ([19000, 150, 51], 19201)):
        with pytest.raises(ValueError, match=rf"bad.json: entry 0: RLE counts cover {total} pixels, the 160x120 "
                                             r"image has 19200"):
            make([dict(good[0], segmentation={"size": [120, 160], "counts": counts})])
    with pytest.raises(ValueError, match=r"entry 0: RLE counts string ends inside a run"):
        make([dict(good[0], segmentation={"size": [120, 160], "counts": "5h"})])
    with pytest.raises(ValueError, match=r"entry 0: image_id 9 is frame 9, outside 1..6"):
        make([dict(good[0], image_id=9)])
    with pytest.raises(ValueError, match=r"entry 0: score must be in \[0, 1\]"):
        make([dict(good[0], score=3.0)])
    imap = tmp_path / "map.json"
    imap.write_text(json.dumps({"17": 1, "18": "frames/000002/rgb.png"}))
    with pytest.raises(ValueError, match=r"entry 0: unknown image_id 5 \(not in .*map.json\)"):
        make([dict(good[0], image_id=5)], image_map=str(imap))
    assert len(make([dict(good[0], image_id=18)], image_map=str(imap))._by_frame[2]) == 1
    with pytest.raises(ValueError, match="needs --coco-json"):
        raise_of(cli_main, ["detect", "--dataset", str(seq), "--detector", "coco", "--out", str(tmp_path / "x.npz")])
    assert frame_of_file_name("a/plant-0003/frames/000012/rgb.png") == ("plant-0003", 12)
    assert frame_of_file_name("cam_left_000042.jpg") == (None, 42)
    assert frame_of_file_name("left.jpg") == (None, None)


def raise_of(fn, argv):
    """Runs the CLI's command function directly, so its ValueError reaches the test."""
    from minksort.cli import _parser_for

    args = _parser_for(argv).parse_args(argv)
    return args.func(args)
