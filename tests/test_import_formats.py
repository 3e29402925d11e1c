"""Importers: fixtures written from each format's documented layout, converted rectangles checked
against the known ones (centre, opening, jaw, angle modulo pi), ``check`` passing on every
imported folder, and a malformed file giving one problem line while the rest is imported.

    python -m pytest -q tests/test_import_formats.py
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from maskgrasp.data.__main__ import main as data_main
from maskgrasp.data.check import check_folder
from maskgrasp.data.dataset import GraspAnythingDataset
from maskgrasp.data.layout import index_folder, read_grasp_labels, read_mask
from maskgrasp.geometry import angle_difference

SIN30, COS30 = 0.5, math.sqrt(3) / 2
# Written by hand from the Cornell readme's layout: four "x y" corner lines per rectangle, the
# first edge along the gripper opening (GR-ConvNet's reading).
AXIS_ALIGNED = "100 50\n140 50\n140 60\n100 60\n"  # centre (120, 55), opening 40, jaw 10, 0 deg
# Opening 40 along 30 deg counter-clockwise as displayed (up and to the right), jaw 10.
P1 = (100 + 40 * COS30, 100 - 40 * SIN30)
TILTED = (
    f"100 100\n{P1[0]} {P1[1]}\n{P1[0] + 10 * SIN30} {P1[1] + 10 * COS30}\n"
    f"{100 + 10 * SIN30} {100 + 10 * COS30}\n"
)
TILTED_CENTRE = (100 + 20 * COS30 + 5 * SIN30, 100 - 20 * SIN30 + 5 * COS30)


def write_image(path: Path, width: int = 200, height: int = 150) -> None:
    image = np.full((height, width, 3), 190, np.uint8)
    cv2.rectangle(image, (90, 40), (150, 110), (40, 70, 200), -1)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def import_folder(argv: list[str]) -> int:
    return data_main(["import", *argv])


def assert_grasps(actual: np.ndarray, expected: list[tuple[float, float, float, float, float]]):
    assert actual.shape == (len(expected), 5)
    wanted = np.array(expected)
    np.testing.assert_allclose(actual[:, :4], wanted[:, :4], atol=1e-3)
    assert np.all(angle_difference(actual[:, 4], np.deg2rad(wanted[:, 4])) < 1e-4)


def assert_checks(folder: Path) -> None:
    report = check_folder(folder)
    assert report.exit_status == 0, report.problems
    assert data_main(["check", str(folder)]) == 0


def test_cornell_rectangles_names_negatives_and_a_malformed_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tmp_path / "cornell" / "01"
    write_image(source / "pcd0100r.png")
    (source / "pcd0100cpos.txt").write_text(AXIS_ALIGNED + TILTED + "NaN NaN\n1 2\n3 4\nNaN NaN\n")
    (source / "pcd0100cneg.txt").write_text("115 40\n115 70\n125 70\n125 40\n")
    write_image(source / "pcd0101r.png")
    (source / "pcd0101cpos.txt").write_text(AXIS_ALIGNED)
    write_image(source / "pcd0102r.png")
    (source / "pcd0102cpos.txt").write_text("100 50\n140 fifty\n140 60\n100 60\n")
    names = tmp_path / "names.csv"
    names.write_text("# image,name\npcd0100,coffee mug\n")
    out = tmp_path / "out"

    status = import_folder(
        ["--format", "cornell", str(tmp_path / "cornell"), "--out", str(out), "--names", str(names)]
    )
    errors = capsys.readouterr().err.strip().splitlines()
    assert status == 1  # problems listed, the rest imported
    assert errors == [
        f"problem: {source / 'pcd0100cpos.txt'}: 1 rectangles with NaN corners dropped",
        f"problem: {source / 'pcd0102cpos.txt'}: non-numeric corner coordinates; skipped",
    ]
    assert_checks(out)
    index = index_folder(out)
    assert index.scenes == ["pcd0100", "pcd0101"]
    assert index.object_names == {"pcd0100": ["coffee mug"], "pcd0101": ["object"]}
    prompts = {s.scene: s.prompt for s in index.samples}
    assert prompts == {"pcd0100": "Give me the coffee mug.", "pcd0101": "Give me the object."}
    assert_grasps(
        read_grasp_labels(out / "grasp_label_positive" / "pcd0100_0.pt"),
        [(120, 55, 40, 10, 0), (*TILTED_CENTRE, 40, 10, 30)],
    )
    # The negative closes vertically: first edge (115,40)->(115,70) points down = -90 deg.
    assert_grasps(
        read_grasp_labels(out / "grasp_label_negative" / "pcd0100_0.pt"), [(120, 55, 30, 10, 90)]
    )
    # No mask in Cornell: the union of the positive rectangles.
    mask = read_mask(out / "mask" / "pcd0100_0.npy", (150, 200))
    assert mask[55, 120] and mask[int(TILTED_CENTRE[1]), int(TILTED_CENTRE[0])]
    assert not mask[5, 5]
    info = json.loads((out / "benchmark.json").read_text())
    assert info["counts"]["masks_from_rectangles"] == 2 and len(info["problems"]) == 2


def test_jacquard_degrees_opening_jaw_and_mask(tmp_path: Path) -> None:
    folder = tmp_path / "Jacquard_Dataset_0" / "1a2b3c"
    write_image(folder / "0_1a2b3c_RGB.png")
    # x;y;theta;w;h, theta in degrees turning clockwise as displayed: GR-ConvNet negates it.
    (folder / "0_1a2b3c_grasps.txt").write_text("120;55;30;40;10\n120;55;-90;30;12\n")
    mask = np.zeros((150, 200), np.uint8)
    mask[40:111, 90:151] = 255
    assert cv2.imwrite(str(folder / "0_1a2b3c_mask.png"), mask)
    write_image(folder / "1_1a2b3c_RGB.png")
    (folder / "1_1a2b3c_grasps.txt").write_text("120;55;30;40\n")  # four values: malformed
    write_image(folder / "2_1a2b3c_RGB.png")  # its grasp file is missing
    out = tmp_path / "out"
    names = tmp_path / "names.json"
    names.write_text(json.dumps({"1a2b3c": "toy car"}))

    status = import_folder(
        ["--format", "jacquard", str(tmp_path), "--out", str(out), "--names", str(names)]
    )
    assert status == 1
    assert_checks(out)
    info = json.loads((out / "benchmark.json").read_text())
    assert len(info["problems"]) == 2
    assert "1_1a2b3c_grasps.txt" in info["problems"][0]
    assert "2_1a2b3c_grasps.txt: missing grasp file" in info["problems"][1]
    index = index_folder(out)
    assert index.scenes == ["0-1a2b3c"] and index.object_names == {"0-1a2b3c": ["toy car"]}
    assert_grasps(
        read_grasp_labels(out / "grasp_label_positive" / "0-1a2b3c_0.pt"),
        [(120, 55, 40, 10, -30), (120, 55, 30, 12, 90)],
    )
    written = read_mask(out / "mask" / "0-1a2b3c_0.npy", (150, 200))
    np.testing.assert_array_equal(written, mask > 0)
    assert info["counts"]["masks_from_source"] == 1


def test_multiobject_image_is_one_target(tmp_path: Path) -> None:
    source = tmp_path / "grasp_multiObject"
    write_image(source / "rgbd" / "rgb_0000.jpg")
    write_image(source / "rgbd" / "rgb_0001.png")
    (source / "annotations").mkdir()
    # Two objects' rectangles, one file, no grouping: both belong to the image's one target.
    (source / "annotations" / "rgb_0000_annotations.txt").write_text(AXIS_ALIGNED + TILTED)
    (source / "annotations" / "rgb_0001_annotations.txt").write_text("100 50\n140 50\n140 60\n")
    out = tmp_path / "out"

    assert import_folder(["--format", "multiobject", str(source), "--out", str(out)]) == 1
    assert_checks(out)
    index = index_folder(out)
    assert index.scenes == ["rgb-0000"]
    assert [s.prompt for s in index.samples] == ["Give me any object."]
    assert_grasps(
        read_grasp_labels(out / "grasp_label_positive" / "rgb-0000_0.pt"),
        [(120, 55, 40, 10, 0), (*TILTED_CENTRE, 40, 10, 30)],
    )
    # A JPEG source is copied, not re-encoded.
    assert (out / "image" / "rgb-0000.jpg").read_bytes() == (
        source / "rgbd" / "rgb_0000.jpg"
    ).read_bytes()
    info = json.loads((out / "benchmark.json").read_text())
    assert info["problems"] == [
        f"{source / 'annotations' / 'rgb_0001_annotations.txt'}: "
        "expected groups of four 'x y' corner lines; skipped"
    ]


def test_labels_json_and_csv_give_the_same_folder_content(tmp_path: Path) -> None:
    write_image(tmp_path / "photos" / "a.png")
    write_image(tmp_path / "photos" / "b.png")
    mask = np.zeros((150, 200), np.uint8)
    mask[40:111, 90:151] = 1
    (tmp_path / "masks").mkdir()
    assert cv2.imwrite(str(tmp_path / "masks" / "a_mug.png"), mask)
    labels = {
        "images": [
            {
                "image": "photos/a.png",
                "objects": [
                    {
                        "name": "mug",
                        "prompt": "Pick up the mug by its body.",
                        "grasps": [[120, 55, 40, 10, 0], [*TILTED_CENTRE, 40, 10, 30]],
                        "negative_grasps": [[120, 55, 30, 10, 90]],
                        "mask": "masks/a_mug.png",
                    },
                    {"name": "pen", "grasps": [[60, 100, 20, 8, -45]]},
                ],
                "absent": [{"prompt": "Give me the banana.", "name": "banana"}],
            },
            {"image": "photos/b.png", "objects": [{"name": "pen", "grasps": [[60, 100, 20]]}]},
            {"image": "photos/missing.png", "objects": []},
        ]
    }
    (tmp_path / "labels.json").write_text(json.dumps(labels))
    out = tmp_path / "from_json"
    assert (
        import_folder(["--format", "labels", str(tmp_path / "labels.json"), "--out", str(out)]) == 1
    )
    assert_checks(out)
    info = json.loads((out / "benchmark.json").read_text())
    assert len(info["problems"]) == 2
    assert "image entry 1" in info["problems"][0] and "missing.png" in info["problems"][1]
    index = index_folder(out)
    assert index.object_names == {"a": ["mug", "pen"]}
    assert [(s.prompt, s.present) for s in index.samples] == [
        ("Pick up the mug by its body.", True),
        ("Give me the pen.", True),
        ("Give me the banana.", False),
    ]
    assert_grasps(
        read_grasp_labels(out / "grasp_label_positive" / "a_0.pt"),
        [(120, 55, 40, 10, 0), (*TILTED_CENTRE, 40, 10, 30)],
    )
    assert_grasps(
        read_grasp_labels(out / "grasp_label_positive" / "a_1.pt"), [(60, 100, 20, 8, -45)]
    )
    np.testing.assert_array_equal(read_mask(out / "mask" / "a_0.npy", (150, 200)), mask > 0)

    rows = [
        "image,object,name,prompt,x,y,w,h,angle_deg,mask",
        "photos/a.png,1,mug,Pick up the mug by its body.,120,55,40,10,0,masks/a_mug.png",
        f"photos/a.png,1,mug,Pick up the mug by its body.,{TILTED_CENTRE[0]},{TILTED_CENTRE[1]},40,10,30,masks/a_mug.png",
        "photos/a.png,2,pen,,60,100,20,8,-45,",
        "photos/a.png,,banana,Give me the banana.,,,,,,",
    ]
    (tmp_path / "labels.csv").write_text("\n".join(rows) + "\n")
    from_csv = tmp_path / "from_csv"
    assert (
        import_folder(["--format", "labels", str(tmp_path / "labels.csv"), "--out", str(from_csv)])
        == 0
    )
    assert_checks(from_csv)
    assert [(s.prompt, s.present) for s in index_folder(from_csv).samples] == [
        (s.prompt, s.present) for s in index.samples
    ]
    for stem in ("a_0", "a_1"):
        np.testing.assert_allclose(
            read_grasp_labels(from_csv / "grasp_label_positive" / f"{stem}.pt"),
            read_grasp_labels(out / "grasp_label_positive" / f"{stem}.pt"),
            atol=1e-4,
        )
    # The imported folder loads as training items (masks, grasps, prompts at the model size).
    item = GraspAnythingDataset(from_csv, input_size=128)[0]
    assert item["gt_present"] and len(item["gt_grasps"]) == 2
    assert item["gt_instance_masks"].shape == (2, 128, 128)


def test_refusals_leave_nothing_behind(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert import_folder(["--format", "cornell", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    assert import_folder(["--format", "cornell", str(empty), "--out", str(out)]) == 2
    assert "no pcdNNNNr.png image found" in capsys.readouterr().err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["empty"]
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    write_image(empty / "pcd0100r.png")
    (empty / "pcd0100cpos.txt").write_text(AXIS_ALIGNED)
    assert import_folder(["--format", "cornell", str(empty), "--out", str(out)]) == 2
    assert (out / "keep.txt").read_text() == "mine"
    assert import_folder(["--format", "cornell", str(empty), "--out", str(out), "--overwrite"]) == 0
    assert not (out / "keep.txt").exists() and (out / "image" / "pcd0100.jpg").is_file()
