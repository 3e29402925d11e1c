"""Tests of service.depth and service.pose: depth decoding and limits, alignment,
back-projection, quaternions.

Depth maps are built by hand (planes at known depths, holes, steps) and written as real 16-bit
PNG and .npy files. Run with ``pytest tests/test_pose.py``.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from service.depth import DepthError, check_aligned, decode_depth
from service.pose import (
    CameraIntrinsics,
    depth_estimates,
    exceeds_opening,
    grasp_poses,
    inner_region_samples,
    metric_gripper_filter,
    metric_lengths,
    yaw_quaternion,
)

CAMERA = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5, depth_scale=0.001)


def _png_bytes(depth_units: np.ndarray, path: Path) -> bytes:
    Image.fromarray(depth_units.astype(np.uint16)).save(path)
    return path.read_bytes()


def _npy_bytes(array: np.ndarray, path: Path) -> bytes:
    np.save(path, array)
    return path.read_bytes()


def _rotate_vector(quaternion: np.ndarray, vector: np.ndarray) -> np.ndarray:
    x, y, z, w = quaternion
    imaginary = np.array([x, y, z])
    return (
        vector
        + 2 * w * np.cross(imaginary, vector)
        + 2 * np.cross(imaginary, np.cross(imaginary, vector))
    )


def test_png_millimetres_decode_to_metres_with_zero_as_missing(tmp_path: Path) -> None:
    units = np.full((6, 8), 750, dtype=np.uint16)
    units[2, 3] = 0
    depth = decode_depth(_png_bytes(units, tmp_path / "depth.png"), depth_scale=0.001)
    assert depth.shape == (6, 8) and depth.dtype == np.float32
    assert np.isnan(depth[2, 3])
    assert np.nanmax(np.abs(depth - 0.75)) < 1e-6


def test_png_with_other_scale(tmp_path: Path) -> None:
    units = np.full((4, 4), 4000, dtype=np.uint16)
    depth = decode_depth(_png_bytes(units, tmp_path / "depth.png"), depth_scale=0.00025)
    assert np.allclose(depth, 1.0)


def test_npy_float_metres_with_invalid_values_become_nan(tmp_path: Path) -> None:
    array = np.full((5, 7), 0.5, dtype=np.float32)
    array[0, 0], array[1, 1], array[2, 2] = np.inf, -1.0, np.nan
    depth = decode_depth(_npy_bytes(array, tmp_path / "depth.npy"), depth_scale=123.0)
    assert np.isnan(depth[0, 0]) and np.isnan(depth[1, 1]) and np.isnan(depth[2, 2])
    assert np.nanmin(depth) == pytest.approx(0.5) and np.nanmax(depth) == pytest.approx(0.5)


def test_colour_png_is_refused(tmp_path: Path) -> None:
    Image.new("RGB", (8, 8), (10, 20, 30)).save(tmp_path / "colour.png")
    with pytest.raises(DepthError) as error:
        decode_depth((tmp_path / "colour.png").read_bytes())
    assert error.value.status_code == 415 and "16-bit" in error.value.message


def test_unknown_format_and_truncated_png_are_refused(tmp_path: Path) -> None:
    with pytest.raises(DepthError) as unknown:
        decode_depth(b"GIF89a" + b"\0" * 64)
    assert unknown.value.status_code == 415
    data = _png_bytes(np.full((64, 64), 900), tmp_path / "depth.png")
    with pytest.raises(DepthError) as truncated:
        decode_depth(data[: len(data) // 2])
    assert truncated.value.code == "invalid_depth" and truncated.value.status_code == 422


def test_oversized_png_refused_from_header(tmp_path: Path) -> None:
    data = _png_bytes(np.full((50, 60), 800), tmp_path / "depth.png")
    with pytest.raises(DepthError) as error:
        decode_depth(data, max_pixels=50 * 60 - 1)
    assert error.value.status_code == 413
    assert decode_depth(data, max_pixels=50 * 60).shape == (50, 60)


def test_upload_over_byte_limit_refused(tmp_path: Path) -> None:
    data = _npy_bytes(np.ones((40, 40), np.float32), tmp_path / "depth.npy")
    with pytest.raises(DepthError) as error:
        decode_depth(data, max_bytes=len(data) - 1)
    assert error.value.status_code == 413


def test_npy_claiming_huge_shape_refused_before_loading() -> None:
    # A header announcing 100000x100000 floats followed by almost nothing: must be refused on the
    # shape, without trying to read 40 GB.
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (100000, 100000), }"
    header += " " * (63 - len(header)) + "\n"
    data = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode() + b"\0" * 16
    with pytest.raises(DepthError) as error:
        decode_depth(data)
    assert error.value.status_code == 413


def test_npy_with_huge_header_refused() -> None:
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2), }" + " " * 60000 + "\n"
    data = b"\x93NUMPY\x02\x00" + len(header).to_bytes(4, "little") + header.encode() + b"\0" * 16
    with pytest.raises(DepthError) as error:
        decode_depth(data)
    assert error.value.code == "invalid_depth" and "header" in error.value.message


def test_npy_wrong_dtype_rank_or_length_refused(tmp_path: Path) -> None:
    for bad in (np.ones((4, 4), np.int64), np.ones((2, 4, 4), np.float32)):
        with pytest.raises(DepthError):
            decode_depth(_npy_bytes(bad, tmp_path / "bad.npy"))
    good = _npy_bytes(np.ones((4, 4), np.float32), tmp_path / "good.npy")
    with pytest.raises(DepthError) as error:
        decode_depth(good[:-8])
    assert "length" in error.value.message


def test_object_npy_is_refused_without_unpickling(tmp_path: Path) -> None:
    array = np.empty((2, 2), dtype=object)
    with pytest.raises(DepthError):
        decode_depth(_npy_bytes(array, tmp_path / "object.npy"))


def test_alignment_check() -> None:
    depth = np.ones((480, 640), np.float32)
    check_aligned(depth, 640, 480)
    with pytest.raises(DepthError) as error:
        check_aligned(depth, 480, 640)
    assert error.value.status_code == 422 and error.value.code == "depth_not_aligned"


def test_intrinsics_from_fields() -> None:
    assert CameraIntrinsics.from_fields({}) is None
    camera = CameraIntrinsics.from_fields({"fx": "600", "fy": 610, "cx": "320", "cy": "240"})
    assert camera == CameraIntrinsics(600.0, 610.0, 320.0, 240.0, 0.001)
    with pytest.raises(DepthError, match="missing"):
        CameraIntrinsics.from_fields({"fx": 600, "fy": 600})
    with pytest.raises(DepthError, match="number"):
        CameraIntrinsics.from_fields({"fx": "six", "fy": 600, "cx": 1, "cy": 1})
    for bad in ({"fx": -1.0}, {"fy": 0.0}, {"depth_scale": 0.0}, {"cx": math.nan}):
        fields: dict[str, object] = {"fx": 600, "fy": 600, "cx": 320, "cy": 240, **bad}
        with pytest.raises(DepthError):
            CameraIntrinsics.from_fields(fields)


def test_flat_plane_gives_known_position_and_opening() -> None:
    plane = np.full((480, 640), 0.8, dtype=np.float32)
    # Centre pixel (400, 300) has its centre at u = 399.5 in the intrinsics' convention.
    grasps = np.array([[400.0, 300.0, 90.0, 30.0, 0.0], [320.0, 240.0, 60.0, 20.0, math.pi / 3]])
    first, second = grasp_poses(grasps, plane, CAMERA)
    assert first["pose_status"] == "ok" and first["depth_valid_fraction"] == 1.0
    pose = first["pose"]
    assert pose is not None
    assert pose["position"]["x"] == pytest.approx(80 * 0.8 / 600)
    assert pose["position"]["y"] == pytest.approx(60 * 0.8 / 600)
    assert pose["position"]["z"] == pytest.approx(0.8)
    assert pose["opening_m"] == pytest.approx(90 * 0.8 / 600)
    assert pose["jaw_m"] == pytest.approx(30 * 0.8 / 600)
    centred = second["pose"]
    assert centred is not None
    assert abs(centred["position"]["x"]) < 1e-12 and abs(centred["position"]["y"]) < 1e-12
    assert centred["opening_m"] == pytest.approx(60 * 0.8 / 600)


def test_opening_depends_on_angle_when_focal_lengths_differ() -> None:
    camera = CameraIntrinsics(fx=500.0, fy=1000.0, cx=0.0, cy=0.0)
    horizontal, _ = metric_lengths([[0, 0, 100, 10, 0.0]], [1.0], camera)
    vertical, vertical_jaw = metric_lengths([[0, 0, 100, 10, -math.pi / 2]], [1.0], camera)
    assert horizontal[0] == pytest.approx(0.2) and vertical[0] == pytest.approx(0.1)
    assert vertical_jaw[0] == pytest.approx(10 / 500)


def test_median_ignores_holes_and_background_at_the_fingers() -> None:
    # An object (0.6 m) 40 px wide on a table (0.9 m); the grasp spans it with fingers on the
    # table on both sides. The inner region only sees the object, despite some sensor holes.
    depth = np.full((200, 200), 0.9, dtype=np.float32)
    depth[:, 80:120] = 0.6
    depth[95:105:2, 95:105:2] = np.nan
    (result,) = grasp_poses([[100.0, 100.0, 60.0, 20.0, 0.0]], depth, CAMERA)
    assert result["pose"] is not None and result["pose"]["position"]["z"] == pytest.approx(0.6)
    assert 0.8 < result["depth_valid_fraction"] < 1.0


def test_holes_give_a_flag_not_a_number() -> None:
    depth = np.full((100, 100), 0.7, dtype=np.float32)
    depth[30:70, 30:70] = np.nan
    results = grasp_poses(
        [
            [50.0, 50.0, 30.0, 12.0, 0.4],
            [15.0, 15.0, 10.0, 6.0, 0.0],
            [150.0, 20.0, 10.0, 6.0, 0.0],
        ],
        depth,
        CAMERA,
    )
    assert results[0] == {
        "pose": None,
        "pose_status": "no_valid_depth",
        "depth_valid_fraction": 0.0,
    }
    assert results[1]["pose_status"] == "ok" and results[1]["pose"] is not None
    assert results[2]["pose"] is None and results[2]["pose_status"] == "outside_depth_image"


def test_mostly_missing_region_is_flagged() -> None:
    depth = np.full((100, 100), np.nan, dtype=np.float32)
    depth[50, 50] = 0.5  # one valid pixel among ~100 is not a depth estimate
    (result,) = grasp_poses([[50.5, 50.5, 40.0, 20.0, 0.0]], depth, CAMERA)
    assert result["pose"] is None and result["pose_status"] == "no_valid_depth"
    assert 0 < result["depth_valid_fraction"] < 0.2


def test_tiny_rectangle_still_samples_its_centre_pixel() -> None:
    depth = np.full((20, 20), 0.4, dtype=np.float32)
    (result,) = grasp_poses([[10.2, 10.7, 0.5, 0.5, 0.0]], depth, CAMERA)
    assert result["pose"] is not None and result["pose"]["position"]["z"] == pytest.approx(0.4)


def test_quaternion_of_known_yaw_maps_closing_axis_onto_image_direction() -> None:
    for angle_deg in (-90.0, -45.0, 0.0, 30.0, 60.0, 89.0):
        angle = math.radians(angle_deg)
        quaternion = yaw_quaternion(angle)[0]
        assert np.linalg.norm(quaternion) == pytest.approx(1.0) and quaternion[3] > 0
        closing = _rotate_vector(quaternion, np.array([1.0, 0.0, 0.0]))
        # Image closing axis is (cos a, -sin a) in (column, row) = optical (x, y).
        assert np.allclose(closing, [math.cos(angle), -math.sin(angle), 0.0])
        approach = _rotate_vector(quaternion, np.array([0.0, 0.0, 1.0]))
        assert np.allclose(approach, [0.0, 0.0, 1.0])
    assert np.allclose(yaw_quaternion(math.radians(60))[0], [0, 0, -0.5, math.sqrt(3) / 2])


def test_pose_orientation_matches_yaw_quaternion() -> None:
    plane = np.full((50, 50), 1.0, dtype=np.float32)
    (result,) = grasp_poses([[25.0, 25.0, 10.0, 4.0, 0.5]], plane, CAMERA)
    assert result["pose"] is not None
    orientation = result["pose"]["orientation"]
    expected = yaw_quaternion(0.5)[0]
    got = [orientation["x"], orientation["y"], orientation["z"], orientation["w"]]
    assert np.allclose(got, expected)


def test_exceeds_opening_flags_only_measured_wide_grasps() -> None:
    depth = np.full((100, 100), 0.6, dtype=np.float32)
    depth[:10, :10] = np.nan
    results = grasp_poses(
        [[50.0, 50.0, 80.0, 10.0, 0.0], [50.0, 50.0, 20.0, 10.0, 0.0], [5.0, 5.0, 6.0, 4.0, 0.0]],
        depth,
        CAMERA,
    )
    # 80 px at 0.6 m and f=600 is 8 cm, 20 px is 2 cm.
    assert exceeds_opening(results, 0.05).tolist() == [True, False, False]
    assert exceeds_opening(results, None).tolist() == [False, False, False]


def test_decoded_png_depth_feeds_grasp_poses_end_to_end(tmp_path: Path) -> None:
    units = np.full((120, 160), 1250, dtype=np.uint16)
    depth = decode_depth(_png_bytes(units, tmp_path / "depth.png"))
    check_aligned(depth, 160, 120)
    camera = CameraIntrinsics(fx=200.0, fy=200.0, cx=79.5, cy=59.5)
    (result,) = grasp_poses([[80.0, 60.0, 40.0, 10.0, 0.0]], depth, camera)
    assert result["pose"] is not None
    assert result["pose"]["position"]["z"] == pytest.approx(1.25)
    assert result["pose"]["opening_m"] == pytest.approx(40 * 1.25 / 200)
    buffer = io.BytesIO()
    np.save(buffer, depth)
    assert np.allclose(decode_depth(buffer.getvalue()), depth)


def test_depth_estimate_is_the_median_of_the_valid_samples() -> None:
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.3, 1.0, (120, 160)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = np.nan
    grasps = np.column_stack(
        [
            rng.uniform(0, 160, 200),
            rng.uniform(0, 120, 200),
            rng.uniform(5, 60, 200),
            rng.uniform(3, 20, 200),
            rng.uniform(-1.5, 1.5, 200),
        ]
    )
    samples = inner_region_samples(grasps, depth)
    estimate, valid_fraction = depth_estimates(grasps, depth, min_valid_fraction=0.0)
    for row, estimated, share in zip(samples, estimate, valid_fraction, strict=True):
        finite = row[np.isfinite(row)]
        assert share == pytest.approx(len(finite) / len(row))
        if len(finite):
            assert estimated == pytest.approx(float(np.median(finite)))
        else:
            assert np.isnan(estimated)


def test_samples_follow_the_rotated_closing_axis() -> None:
    # Depth increases with the column only: a vertical closing axis (angle pi/2) sees one column,
    # a horizontal one sees a spread of columns.
    depth = np.tile(np.arange(1, 201, dtype=np.float32) / 100, (200, 1))  # (H, W), z = (col+1)/100
    vertical = inner_region_samples([[100.5, 100.5, 80.0, 2.0, -math.pi / 2]], depth)[0]
    horizontal = inner_region_samples([[100.5, 100.5, 80.0, 2.0, 0.0]], depth)[0]
    assert np.ptp(vertical) == pytest.approx(0.0, abs=0.011)
    assert np.ptp(horizontal) == pytest.approx(0.40, abs=0.02)  # half of 80 px


def test_metric_gripper_filter_keeps_narrow_and_unmeasured_grasps() -> None:
    depth = np.full((100, 100), 0.6, dtype=np.float32)
    depth[:40, :40] = np.nan
    # The third grasp opens 6 cm wide if it were at 0.6 m, but its region has no depth at all.
    grasps = np.array(
        [[50.0, 70.0, 80.0, 10.0, 0.0], [50.0, 70.0, 20.0, 10.0, 0.0], [10.0, 10.0, 60.0, 4.0, 0.0]]
    )
    keep = metric_gripper_filter(depth, CAMERA, max_opening_m=0.05)(grasps)
    assert keep.tolist() == [False, True, True]
    jaw_limited = metric_gripper_filter(depth, CAMERA, min_jaw_m=0.005)(grasps)
    assert jaw_limited.tolist() == [True, True, True]  # 10 px at 0.6 m, f=600 is 1 cm
    assert metric_gripper_filter(depth, CAMERA, min_jaw_m=0.02)(grasps).tolist() == [
        False,
        False,
        True,
    ]
