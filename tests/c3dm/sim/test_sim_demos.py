"""MCAP round trip: written arrays come back identical; the reader returns a DemoSet."""

import numpy as np

from c3dm.data import DemoSet
from c3dm.sim.demos import DemoWriter, read_demos, record_demos
from c3dm.sim.tasks import make_task


def test_mcap_round_trip_identical(tmp_path):
    task = make_task("place-red-in-green")
    frame, space = task.workspace.frame(16, 4), task.space
    rng = np.random.default_rng(0)
    written = []
    meta = {
        "task": task.name,
        "backend": "pybullet",
        "observation": "rgb",
        "seed": 0,
        "options": task.options,
        "space": space.to_dict(),
        "frame": frame.to_dict(),
    }
    with DemoWriter(tmp_path / "x.mcap", meta) as w:
        for i in range(3):
            obs = {
                "image": rng.integers(0, 256, (16, 16, 3), dtype=np.uint8),
                "image_hr": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
                "depth": rng.random((16, 16, 1), dtype=np.float32),
                "depth_hr": rng.random((64, 64, 1), dtype=np.float32),
            }
            action = rng.normal(size=12)
            w.add(
                obs,
                action,
                episode=i,
                step=0,
                seed=i,
                score=float(i != 1),
                oracle_success=i != 1,
                frame=frame,
            )
            written.append((obs, action))
    every = read_demos(tmp_path / "x.mcap", successful_only=False)
    assert isinstance(every, DemoSet) and len(every) == 3
    for i, (obs, action) in enumerate(written):
        np.testing.assert_array_equal(every.image[i], obs["image"])
        np.testing.assert_array_equal(every.image_hr[i], obs["image_hr"])
        np.testing.assert_array_equal(every.action[i], action)
    depth = read_demos(tmp_path / "x.mcap", successful_only=False, observation="depth")
    for i, (obs, _) in enumerate(written):
        np.testing.assert_array_equal(depth.image[i], obs["depth"])
        np.testing.assert_array_equal(depth.image_hr[i], obs["depth_hr"])
    ok = read_demos(tmp_path / "x.mcap")
    assert len(ok) == 2 and ok.meta["episodes"] == [0, 2]
    assert ok.frame == frame and ok.space == space


def test_record_and_read(tmp_path):
    out = tmp_path / "d.mcap"
    res = record_demos(
        "place-red-in-green", "mujoco", 2, 5, out, image_size=16, distractors="unseen"
    )
    assert res["successful_episodes"] == 2
    ds = read_demos(out)
    assert ds.image.shape == (2, 16, 16, 3) and ds.image_hr.shape == (2, 64, 64, 3)
    assert ds.meta["task"] == "place-red-in-green" and ds.meta["episode_seeds"] == [5, 6]
    assert ds.meta["options"] == {"distractors": "unseen"}
    assert np.all(ds.space.wrap(ds.action) == ds.action)


def test_the_library_recorder_names_the_default_backend_it_ran_on(tmp_path):
    """``c3dm.episodes.record_demos`` without a backend runs the task's first one and says so
    in the summary and in the file (it used to say ``none``)."""
    from c3dm.episodes import record_demos as record

    summary = record("place-red-in-green", 1, 0, tmp_path / "d.mcap", image_size=16)
    assert summary["backend"] == "pybullet"
    assert read_demos(tmp_path / "d.mcap").meta["backend"] == "pybullet"
