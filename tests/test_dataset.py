"""LiberoPlusWindows over small LIBERO+ files written with the annotator's own writer (no simulator)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from slotvla.data.annotate import write_episode
from slotvla.data.dataset import LiberoPlusWindows, collate

H = W = 16


def _episode(T: int, G: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    instance = np.zeros((T, H, W), dtype=np.uint8)
    boxes = np.zeros((T, G, 4), dtype=np.float32)
    valid = np.zeros((T, G), dtype=bool)
    for t in range(T):
        for g in range(G - 1):  # the last object is never visible
            r, c = 2 * g, t % 8
            instance[t, r : r + 2, c : c + 3] = g + 1
            boxes[t, g] = [(c + 1.5) / W, (r + 1) / H, 3 / W, 2 / H]
            valid[t, g] = True
    return {
        "rgb": rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8),
        "depth": np.where(instance > 0, 1.0, 0.0).astype(np.float16),
        "instance": instance,
        "boxes": boxes,
        "box_valid": valid,
        "actions": np.tile(np.arange(T, dtype=np.float32)[:, None], (1, 7)),  # action t = [t]*7
        "proprio": rng.normal(size=(T, 8)).astype(np.float32),
        "states": np.zeros((T, 3)),
        "frame_index": np.arange(T),
    }


def _write_file(path, objects, relevant, episodes, incomplete=()):
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs.update(suite=path.parent.name, task_name=path.stem, instruction=f"do {path.stem}",
                       camera="agentview", image_size=H, objects=json.dumps(objects),
                       relevant=json.dumps(relevant))
        for key, ep in episodes.items():
            g = f.create_group(f"data/{key}")
            write_episode(g, ep)
            g.attrs["complete"] = key not in incomplete


@pytest.fixture()
def root(tmp_path):
    _write_file(tmp_path / "suite_a" / "task_one.hdf5", ["bowl_1", "plate_1", "robot"], [True, False, True],
                {f"demo_{i}": _episode(10, 3, i) for i in range(6)}, incomplete=("demo_5",))
    _write_file(tmp_path / "suite_b" / "task_two.hdf5", ["a_1", "b_1", "c_1", "d_1", "robot"],
                [False, True, False, False, True], {"demo_0": _episode(5, 5, 9)})
    return tmp_path


def test_item_layout_and_values(root):
    ds = LiberoPlusWindows(root, window=4, split="all")
    assert ds.max_objects == 5  # G padded to the most objects of any file
    assert len(ds) == 5 * (10 - 4 + 1) + (5 - 4 + 1)  # incomplete demo_5 left out
    item = ds[2]  # task_one demo_0, frames 2..5
    assert item["images"].shape == (4, 3, H, W) and item["images"].dtype == torch.float32
    assert item["images"].min() >= 0.0 and item["images"].max() <= 1.0
    assert item["boxes"].shape == (4, 5, 4) and item["box_valid"].shape == (4, 5)
    assert item["masks"].shape == (4, 5, H, W) and item["masks"].dtype == torch.bool
    assert item["actions"][:, 0].tolist() == [2, 3, 4, 5]  # consecutive frames from the window start
    assert item["instance_ids"][0].tolist() == [1, 2, 3, 0, 0]  # stable ids, 0 for padding
    assert item["relevant"][0].tolist() == [True, False, True, False, False]
    assert item["box_valid"][0].tolist() == [True, True, False, False, False]
    assert item["episode_key"] == "suite_a/task_one/demo_0" and item["instruction"] == "do task_one"


def test_masks_match_instance_map_and_boxes(root):
    ds = LiberoPlusWindows(root, window=2, split="all")
    item = ds[0]
    for t in range(2):
        for g in range(2):
            ys, xs = torch.nonzero(item["masks"][t, g], as_tuple=True)
            cx, cy, w, h = item["boxes"][t, g].tolist()
            assert xs.min() / W == pytest.approx(cx - w / 2) and (xs.max() + 1) / W == pytest.approx(cx + w / 2)
            assert ys.min() / H == pytest.approx(cy - h / 2) and (ys.max() + 1) / H == pytest.approx(cy + h / 2)
        assert not item["masks"][t, 2].any()  # never visible


def test_splits_are_disjoint_and_cover_all(root):
    train = LiberoPlusWindows(root, window=4, split="train", val_fraction=0.4)
    val = LiberoPlusWindows(root, window=4, split="val", val_fraction=0.4)
    every = LiberoPlusWindows(root, window=4, split="all")
    keys = lambda d: {(e.path, e.key) for e in d.episodes}  # noqa: E731
    assert keys(train).isdisjoint(keys(val))
    assert keys(train) | keys(val) == keys(every)


def test_suites_filter_stride_and_collate(root):
    ds = LiberoPlusWindows(root, window=3, suites=["suite_a"], split="all", stride=2)
    assert len(ds) == 5 * 4  # starts 0, 2, 4, 6 in each of 5 complete episodes
    batch = collate([ds[0], ds[1]])
    assert batch["images"].shape == (2, 3, 3, H, W)
    assert batch["instruction"] == ["do task_one", "do task_one"]
    assert ds.actions().shape == (50, 7)


def test_bad_arguments_name_the_field(root, tmp_path):
    with pytest.raises(ValueError, match="split"):
        LiberoPlusWindows(root, split="test")
    with pytest.raises(FileNotFoundError):
        LiberoPlusWindows(tmp_path / "nothing")


def test_several_roots_add_their_episodes_and_keep_the_first_roots_split(root, tmp_path_factory):
    noisy = tmp_path_factory.mktemp("libero_plus_noise")
    _write_file(noisy / "suite_a" / "task_one.hdf5", ["bowl_1", "plate_1", "robot"], [True, False, True],
                {f"demo_{i}": _episode(10, 3, 20 + i) for i in range(3)})
    alone = LiberoPlusWindows(root, window=4, split="train", val_fraction=0.4)
    both = LiberoPlusWindows(f"{root},{noisy}", window=4, split="all")
    assert len(both) == len(LiberoPlusWindows(root, window=4, split="all")) + 3 * (10 - 4 + 1)
    keys = {both[i]["episode_key"] for i in range(len(both))}
    # demo_0 of each root is its own episode (stage 1 groups windows by this key)
    assert {"suite_a/task_one/demo_0", f"{noisy.name}:suite_a/task_one/demo_0"} <= keys
    listed = LiberoPlusWindows([root, noisy], window=4, split="train", val_fraction=0.4)
    first = {(e.path, e.key) for e in listed.episodes if Path(e.path).is_relative_to(root)}
    assert first == {(e.path, e.key) for e in alone.episodes}  # adding a root moves none of the first's


def test_two_roots_with_one_folder_name_are_refused(root, tmp_path_factory):
    other = tmp_path_factory.mktemp("x") / root.name
    other.mkdir()
    with pytest.raises(ValueError, match="distinct names"):
        LiberoPlusWindows([root, other])


def test_a_root_with_no_files_is_refused_even_beside_one_with_files(root, tmp_path_factory):
    empty = tmp_path_factory.mktemp("libero_plus_noise")
    with pytest.raises(FileNotFoundError, match="libero_plus_noise"):
        LiberoPlusWindows([root, empty])
    noisy = tmp_path_factory.mktemp("noisy_b")
    _write_file(noisy / "suite_b" / "task_two.hdf5", ["a_1", "robot"], [True, True], {"demo_0": _episode(5, 2, 1)})
    with pytest.raises(FileNotFoundError, match="for suites suite_a"):
        LiberoPlusWindows([root, noisy], suites=["suite_a"])
