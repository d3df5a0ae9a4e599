"""`slotvla stats` on small LIBERO+ files named after real tasks (BDDL files read, no simulator)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from slotvla.data.stats import KEYS, format_table, layout_signature, suite_stats


def _write(root, suite, task, objects, relevant, valid_per_episode):
    path = root / suite / f"{task}.hdf5"
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs.update(suite=suite, task_name=task, instruction=task, camera="agentview", image_size=8,
                       objects=json.dumps(objects), relevant=json.dumps(relevant))
        for i, valid in enumerate(valid_per_episode):
            g = f.create_group(f"data/demo_{i}")
            g.create_dataset("box_valid", data=np.asarray(valid, dtype=bool))
            g.create_dataset("actions", data=np.zeros((len(valid), 7), np.float32))
            g.attrs["complete"] = True
        g = f.create_group(f"data/demo_{len(valid_per_episode)}")  # an unfinished episode: not counted
        g.create_dataset("box_valid", data=np.ones((50, len(objects)), bool))


def test_layout_signature_ignores_who_stands_where():
    a = [["on", "bowl_1", "plate_region"], ["on", "bowl_2", "stove_region"]]
    b = [["on", "bowl_2", "plate_region"], ["on", "bowl_1", "stove_region"]]
    assert layout_signature(a) == layout_signature(b)
    assert layout_signature(a) != layout_signature([["on", "bowl_1", "cabinet_region"]])


def test_suite_stats_counts(tmp_path):
    obj = ["pick_up_the_alphabet_soup_and_place_it_in_the_basket", "pick_up_the_ketchup_and_place_it_in_the_basket"]
    _write(tmp_path, "libero_object", obj[0], ["alphabet_soup_1", "basket_1", "milk_1", "robot"],
           [True, True, False, True], [[[1, 1, 0, 1], [1, 0, 1, 1]], [[1, 1, 1, 1]]])
    _write(tmp_path, "libero_object", obj[1], ["ketchup_1", "basket_1", "robot"], [True, True, True],
           [[[1, 1, 1]]])
    sp = ["pick_up_the_black_bowl_on_the_stove_and_place_it_on_the_plate",
          "pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate"]
    _write(tmp_path, "libero_spatial", sp[0], ["akita_black_bowl_1", "plate_1", "robot"], [True, True, True],
           [[[1, 1, 1]]])
    _write(tmp_path, "libero_spatial", sp[1], ["akita_black_bowl_1", "plate_1", "robot"], [True, True, True],
           [[[0, 1, 1]]])
    stats = suite_stats(tmp_path)
    assert set(stats) == {"libero_object", "libero_spatial"}
    o = stats["libero_object"]
    assert set(KEYS) <= set(o)
    assert o["tasks"] == 2 and o["object_layouts"] == 1  # every libero_object task has one arrangement
    assert o["objects"] == 4  # alphabet_soup, basket, milk, ketchup: the robot is not counted
    assert (o["tr_objects_min"], o["tr_objects_max"]) == (3, 3)
    assert o["frames"] == 4 and o["episodes"] == 3
    assert o["bboxes"] == 3 + 3 + 4 + 3
    assert o["tr_bboxes"] == 3 + 2 + 3 + 3  # milk_1 is not relevant
    s = stats["libero_spatial"]
    assert s["object_layouts"] == 2 and s["bboxes"] == 5 and s["tr_bboxes"] == 5
    table = format_table(stats, paper=False)
    assert "# Object Layouts | 1 | 2 |" in table and "# TR Objects | 3-3 | 3-3 |" in table


def test_the_table_puts_the_papers_four_columns_beside_ours(tmp_path, capsys):
    from slotvla.cli import main

    ours = {"libero_goal": {"tasks": 10, "object_layouts": 1, "objects": 7, "tr_objects_min": 2, "tr_objects_max": 3,
                            "frames": 1283, "bboxes": 10186, "tr_bboxes": 3510, "episodes": 10}}  # fmt: skip
    path = tmp_path / "stats.json"
    path.write_text(json.dumps(ours))
    assert main(["stats", str(path)]) == 0  # the committed statistics file, no LIBERO+ files needed
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == ("| Statistics | L-Object | L-Object (paper) | L-Goal | L-Goal (paper) | L-Spatial | "
                        "L-Spatial (paper) | L-Long | L-Long (paper) |")
    # a suite without data is "-" beside the paper's figure; the paper gives no episode count
    assert "| # Total Frames | - | 72,063 | 1,283 | 54,779 | - | 47,253 | - | 84,896 |" in lines
    assert "| # TR Objects | - | 2-3 | 2-3 | 2-3 | - | 3-4 | - | 3-4 |" in lines
    assert "| # Episodes | - | - | 10 | - | - | - | - | - |" in lines


def test_a_statistics_file_that_is_not_one_is_refused_by_name(tmp_path, capsys):
    from slotvla.cli import main

    bad = tmp_path / "bad.json"
    for text, expected in (("{not json", "is not JSON"), ("{}", "holds no suites"),
                           ('{"libero_goal": {"tasks": 10}}', "suite 'libero_goal' lacks object_layouts")):
        bad.write_text(text)
        assert main(["stats", str(bad)]) == 2
        assert expected in capsys.readouterr().err
    assert main(["stats", str(tmp_path / "absent")]) == 2
    assert "neither a folder nor a statistics file" in capsys.readouterr().err


def test_unknown_task_is_an_error(tmp_path):
    _write(tmp_path, "libero_goal", "no_such_task", ["a_1", "robot"], [True, True], [[[1, 1]]])
    with pytest.raises(ValueError, match="no_such_task"):
        suite_stats(tmp_path)
