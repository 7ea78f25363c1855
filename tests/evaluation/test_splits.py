"""The shipped split files name exactly the paper's sequences; parsing errors and disk lookup."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from ltmvo.errors import DataError, LtmvoError
from ltmvo.evaluation.splits import (
    FrameRef,
    MissingSequencesError,
    Split,
    list_splits,
    load_split,
    read_frame_list,
    read_split_file,
    resolve_split,
    sequence_path,
)

ODOMETRY_TRAIN = ("00", "01", "02", "03", "04", "05", "06", "07", "08")

# supplementary Table 12, in its order
TABLE12 = tuple(
    f"{d}_sync"
    for d in [
        "2011_09_26_drive_0036",
        "2011_09_26_drive_0086",
        "2011_09_26_drive_0101",
        "2011_09_26_drive_0117",
        "2011_09_29_drive_0071",
        "2011_10_03_drive_0047",
        "2011_09_26_drive_0059",
        "2011_09_26_drive_0027",
        "2011_09_26_drive_0009",
        "2011_09_26_drive_0013",
        "2011_09_26_drive_0029",
        "2011_09_26_drive_0064",
        "2011_09_26_drive_0084",
        "2011_09_26_drive_0096",
        "2011_09_26_drive_0106",
        "2011_09_26_drive_0056",
        "2011_09_26_drive_0023",
        "2011_09_26_drive_0093",
    ]
)

EIGEN_DRIVES = (
    [
        f"2011_09_26_drive_{n}_sync"
        for n in (
            "0002 0009 0013 0020 0023 0027 0029 0036 0046 0048 0052 0056 0059 0064 0084 0086 0093 0096 0101 0106 0117"
        ).split()
    ]
    + ["2011_09_28_drive_0002_sync", "2011_09_29_drive_0071_sync"]
    + [f"2011_09_30_drive_{n}_sync" for n in ("0016", "0018", "0027")]
    + [f"2011_10_03_drive_{n}_sync" for n in ("0027", "0047")]
)

TUM_TRAIN = tuple(
    f"rgbd_dataset_freiburg{s}"
    for s in [
        "1_360",
        "1_floor",
        "1_room",
        "1_desk",
        "1_desk2",
        "1_plant",
        "1_teddy",
        "2_xyz",
        "2_coke",
        "2_flowerbouquet",
        "2_pioneer_slam",
        "2_pioneer_slam2",
        "3_teddy",
        "3_sitting_xyz",
        "3_sitting_halfsphere",
        "3_nostructure_notexture_far",
        "3_nostructure_texture_far",
        "3_structure_notexture_near",
        "3_structure_texture_near",
    ]
)
TUM_TEST = tuple(
    f"rgbd_dataset_freiburg{s}"
    for s in [
        "2_desk",
        "2_360_kidnap",
        "2_pioneer_360",
        "2_pioneer_slam3",
        "3_large_cabinet",
        "3_sitting_static",
        "3_nostructure_notexture_near_withloop",
        "3_nostructure_texture_near_withloop",
        "3_structure_notexture_far",
        "3_structure_texture_far",
    ]
)


def test_the_shipped_splits() -> None:
    assert list_splits() == ("eigen_test", "kitti_odometry", "kitti_odometry_11_21", "kitti_raw_table12", "tum_xue2019")
    for name in list_splits():
        split = load_split(name)
        assert split.name == name and split.note  # every file has a header saying where it comes from


def test_kitti_odometry_splits() -> None:
    split = load_split("kitti_odometry")
    assert (split.dataset, split.train, split.test) == ("kitti_odometry", ODOMETRY_TRAIN, ("09", "10"))
    hidden = load_split("kitti_odometry_11_21")
    assert hidden.train == ODOMETRY_TRAIN
    assert hidden.test == tuple(f"{i}" for i in range(11, 22))
    assert "pseudo ground truth" in hidden.note and "ORB-SLAM2" in hidden.note and "--gt-dir" in hidden.note


def test_kitti_raw_table12() -> None:
    split = load_split("kitti_raw_table12")
    assert (split.dataset, split.train, split.test) == ("kitti_raw", (), TABLE12)
    assert len(split.test) == 18
    assert "OXTS" in split.note
    assert set(TABLE12) <= set(EIGEN_DRIVES)  # what the header claims


def test_eigen_test_split() -> None:
    split = load_split("eigen_test")
    assert split.dataset == "eigen" and split.train == ()
    assert sorted(split.test) == sorted(EIGEN_DRIVES) and len(split.test) == 28
    assert len(split.frames) == 697
    assert len(set(split.frames)) == 697
    assert {f.side for f in split.frames} == {"l"}
    counts = Counter(f.drive for f in split.frames)
    assert counts["2011_09_26_drive_0048_sync"] == 22
    assert all(n == 25 for d, n in counts.items() if d != "2011_09_26_drive_0048_sync")
    assert split.frames[0] == FrameRef("2011_09_26/2011_09_26_drive_0002_sync", 69, "l")
    assert split.frames[-1] == FrameRef("2011_10_03/2011_10_03_drive_0047_sync", 768, "l")


def test_tum_split_says_where_it_comes_from() -> None:
    split = load_split("tum_xue2019")
    assert (split.dataset, split.train, split.test) == ("tum", TUM_TRAIN, TUM_TEST)
    assert "download script" in split.note and "not from the paper" in split.note


def test_unknown_split_lists_the_known_ones() -> None:
    with pytest.raises(LtmvoError, match="unknown split 'kitti'.*kitti_odometry_11_21"):
        load_split("kitti")


def test_frame_paths() -> None:
    frame = FrameRef("2011_09_26/2011_09_26_drive_0002_sync", 69, "r")
    assert (frame.date, frame.drive, frame.camera) == ("2011_09_26", "2011_09_26_drive_0002_sync", 3)
    root = Path("/data/raw")
    assert frame.image_path(root) == root / "2011_09_26/2011_09_26_drive_0002_sync/image_03/data/0000000069.png"
    assert frame.velodyne_path(root).as_posix().endswith("drive_0002_sync/velodyne_points/data/0000000069.bin")
    assert frame.calib_dir(root) == root / "2011_09_26"


def test_read_frame_list(tmp_path: Path) -> None:
    path = tmp_path / "test_files.txt"
    path.write_text(
        "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n\n2011_09_28/2011_09_28_drive_0002_sync 12 r\n"
    )
    assert read_frame_list(path) == (
        FrameRef("2011_09_26/2011_09_26_drive_0002_sync", 69, "l"),
        FrameRef("2011_09_28/2011_09_28_drive_0002_sync", 12, "r"),
    )
    path.write_text("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n2011_09_26/2011_09_28_drive_0002_sync 1 l\n")
    with pytest.raises(DataError, match=r"test_files\.txt:2: expected a folder like"):
        read_frame_list(path)


def test_custom_split_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.txt"
    path.write_text("# my split\n#  second line\ndataset kitti_odometry\ntrain 00\n# a later comment\n\ntest 05\n")
    split = read_split_file(path)
    assert split == Split("mine", "kitti_odometry", ("00",), ("05",), "my split\nsecond line")
    assert split.sequences() == ("00", "05")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("train 00\n", r":1: 'train' before the 'dataset' line"),
        ("dataset kitti\n", r":1: expected 'dataset' and one of"),
        ("dataset tum\ndataset tum\n", r":2: a second 'dataset' line"),
        ("# h\ndataset kitti_odometry\ntrain 0\n", r":3: '0' is not a kitti_odometry sequence"),
        ("dataset kitti_odometry\ntrain 00\ntest 00\n", r":3: 00 already listed on line 2"),
        ("dataset kitti_odometry\nvalidate 00\n", r":2: unknown entry 'validate'"),
        ("dataset kitti_odometry\ntest 00 01\n", r":2: expected 'test SEQUENCE'"),
        ("dataset tum\nframe 2011_09_26/2011_09_26_drive_0002_sync 1 l\n", r":2: 'frame' lines belong to"),
        ("dataset kitti_raw\ntest 2011_09_26_drive_0002\n", r":2: '2011_09_26_drive_0002' is not a kitti_raw"),
        (
            "dataset eigen\ntest 2011_09_26_drive_0002_sync\nframe 2011_09_26/2011_09_26_drive_0009_sync 1 l\n",
            r":3: frame of 2011_09_26_drive_0009_sync, which is not a train or test sequence",
        ),
        (
            "dataset eigen\ntest 2011_09_26_drive_0002_sync\nframe 2011_09_26/2011_09_26_drive_0002_sync 1 x\n",
            r":3: expected side 'l' or 'r'",
        ),
        ("# only a header\n", r"bad\.txt: no 'dataset' line"),
        ("dataset tum\n", r"bad\.txt: no train or test sequence"),
    ],
)
def test_split_file_errors_name_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(DataError, match=r"bad\.txt" + (message if message.startswith(":") else "")):
        read_split_file(path)
    with pytest.raises(DataError, match=message):
        read_split_file(path)


def test_sequence_paths_follow_each_layout(tmp_path: Path) -> None:
    assert sequence_path("kitti_odometry", tmp_path, "09") == tmp_path / "sequences" / "09"
    assert sequence_path("eigen", tmp_path, "2011_09_30_drive_0016_sync") == (
        tmp_path / "2011_09_30" / "2011_09_30_drive_0016_sync"
    )
    assert sequence_path("tum", tmp_path, "rgbd_dataset_freiburg1_360") == tmp_path / "rgbd_dataset_freiburg1_360"
    with pytest.raises(DataError, match="not a tum sequence"):
        sequence_path("tum", tmp_path, "freiburg1_360")


def test_resolve_split_lists_every_missing_sequence(tmp_path: Path) -> None:
    for seq in ("00", "01", "02", "03", "04", "05", "09"):
        (tmp_path / "sequences" / seq).mkdir(parents=True)
    (tmp_path / "sequences" / "10").write_text("a file, not a sequence folder")
    with pytest.raises(MissingSequencesError, match=r"4 of 11 sequences missing .*: 06, 07, 08, 10") as err:
        resolve_split("kitti_odometry", tmp_path)
    assert err.value.missing == ("06", "07", "08", "10")
    assert isinstance(err.value, LtmvoError)

    present, missing = resolve_split("kitti_odometry", tmp_path, allow_missing=True)
    assert present == tuple(tmp_path / "sequences" / s for s in ("00", "01", "02", "03", "04", "05", "09"))
    assert missing == ("06", "07", "08", "10")
    assert [p.name for p in present] == ["00", "01", "02", "03", "04", "05", "09"]

    with pytest.raises(MissingSequencesError, match=r"\(test\): 1 of 2 .*: 10"):
        resolve_split(load_split("kitti_odometry"), tmp_path, part="test")
    assert resolve_split("kitti_odometry", tmp_path, part="train", allow_missing=True)[1] == ("06", "07", "08")
    with pytest.raises(MissingSequencesError, match="not 'sequences' itself"):
        resolve_split("kitti_odometry", tmp_path / "sequences")


def test_resolve_split_on_kitti_raw_and_tum_layouts(tmp_path: Path) -> None:
    for seq in TABLE12[:17]:
        (tmp_path / "raw" / seq[:10] / seq).mkdir(parents=True)
    present, missing = resolve_split("kitti_raw_table12", tmp_path / "raw", allow_missing=True)
    assert missing == ("2011_09_26_drive_0093_sync",)
    assert [p.name for p in present] == list(TABLE12[:17])
    assert present[4] == tmp_path / "raw" / "2011_09_29" / "2011_09_29_drive_0071_sync"

    for seq in TUM_TEST:
        (tmp_path / "tum" / seq).mkdir(parents=True)
    present, missing = resolve_split("tum_xue2019", tmp_path / "tum", part="test")
    assert len(present) == 10 and missing == ()
    every_train = r"19 of 29 .*: rgbd_dataset_freiburg1_360, .*, rgbd_dataset_freiburg3_structure_texture_near \("
    with pytest.raises(MissingSequencesError, match=every_train):
        resolve_split("tum_xue2019", tmp_path / "tum")
