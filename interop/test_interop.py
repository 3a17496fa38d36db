"""sidefx ↔ Hugging Face datasets / pyarrow / pandas, both directions."""

import glob
import json
import os
import subprocess
from pathlib import Path

import datasets
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

import lerobot_style as ls

ROOT = Path(__file__).resolve().parent.parent
SIDEFX = os.environ.get("SIDEFX_BIN", str(ROOT / "target/debug/sidefx"))


def sidefx(*args, check=True):
    p = subprocess.run([SIDEFX, *map(str, args)], capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"sidefx {args} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}")
    return p


def sidefx_json(*args):
    return json.loads(sidefx(*args, "--json").stdout)


def fnv1a64(data: bytes) -> str:
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return f"{h:016x}"


def is_vector(feature, length, dtype):
    # datasets 3.x says Sequence, 4.x List; both carry length and an inner Value.
    return getattr(feature, "length", None) == length and feature.feature.dtype == dtype


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("sidefx") / "ds"
    sidefx("dataset", "synth", "--out", root, "--episodes", "4", "--seed", "3")
    return root


def test_datasets_decodes_sidefx_columns_from_metadata(written):
    files = sorted(glob.glob(str(written / "data/*/*.parquet")))
    ds = datasets.load_dataset("parquet", data_files=files, split="train")
    f = ds.features
    assert isinstance(f["observation.images.top"], datasets.Image)
    assert isinstance(f["observation.images.front"], datasets.Image)
    assert is_vector(f["observation.state"], 7, "float32")
    assert is_vector(f["action"], 7, "float32")
    assert f["side_effect"] == datasets.Value("bool")
    assert f["side_effect.kind"] == datasets.Value("int64")
    assert f["timestamp"] == datasets.Value("float32")
    for k in ["frame_index", "episode_index", "index", "task_index"]:
        assert f[k] == datasets.Value("int64")
    info = json.loads((written / "meta/info.json").read_text())
    assert len(ds) == info["total_frames"]
    row = ds[5]
    img = row["observation.images.top"]
    assert isinstance(img, Image.Image) and img.size == (64, 64) and img.mode == "RGB"
    assert row["index"] == 5


def test_lerobot_loader_path_with_features(written):
    info = json.loads((written / "meta/info.json").read_text())
    files = sorted(glob.glob(str(written / "data/*/*.parquet")))
    ds = datasets.Dataset.from_parquet(files, features=ls.hf_features(info["features"]))
    assert len(ds) == info["total_frames"]
    assert np.asarray(ds[0]["observation.images.front"]).shape == (64, 64, 3)


def test_arrow_schema_and_values_match_sidefx(written):
    t = pq.read_table(sorted(glob.glob(str(written / "data/*/*.parquet")))[0])
    s = t.schema
    assert s.field("observation.state").type == pa.list_(pa.float32(), 7)
    assert s.field("observation.images.top").type == pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    assert s.field("side_effect").type == pa.bool_()
    assert s.field("side_effect.kind").type == pa.int64()
    assert s.field("timestamp").type == pa.float32()
    assert b"huggingface" in s.metadata
    d = t.to_pydict()
    for i in [0, 17, len(d["index"]) - 1]:
        e, fr = d["episode_index"][i], d["frame_index"][i]
        got = sidefx_json("dataset", "frame", written, "--episode", e, "--frame", fr)
        np.testing.assert_array_equal(np.float32(got["values"]["observation.state"]), np.float32(d["observation.state"][i]))
        assert got["values"]["side_effect"] == [d["side_effect"][i]]
        assert got["values"]["side_effect.kind"] == [d["side_effect.kind"][i]]
        pixels = np.asarray(Image.open(__import__("io").BytesIO(d["observation.images.top"][i]["bytes"])).convert("RGB"))
        assert got["values"]["observation.images.top"]["pixels_fnv1a64"] == fnv1a64(pixels.tobytes())


def test_meta_files_read_with_pandas_and_pyarrow(written):
    info = json.loads((written / "meta/info.json").read_text())
    tasks = pd.read_parquet(written / "meta/tasks.parquet")
    assert tasks.index.name == "task"
    assert list(tasks["task_index"]) == list(range(info["total_tasks"]))
    eps = pd.read_parquet(written / "meta/episodes/chunk-000/file-000.parquet")
    assert list(eps["episode_index"]) == list(range(info["total_episodes"]))
    assert (eps["dataset_to_index"] - eps["dataset_from_index"] == eps["length"]).all()
    assert eps["dataset_to_index"].iloc[-1] == info["total_frames"]
    assert all(len(t) == 1 and t[0] in set(tasks.index) for t in eps["tasks"])
    assert np.asarray(eps["stats/action/mean"].iloc[0]).shape == (7,)
    img_mean = np.stack([np.stack(x) for x in eps["stats/observation.images.top/mean"].iloc[0]])
    assert img_mean.shape == (3, 1, 1)
    stats = json.loads((written / "meta/stats.json").read_text())
    for key in ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"]:
        assert key in stats["action"], key
    assert stats["action"]["count"] == [info["total_frames"]]
    assert np.asarray(stats["observation.images.top"]["mean"]).shape == (3, 1, 1)
    # Our stats agree with numpy over the data.
    t = pq.read_table(sorted(glob.glob(str(written / "data/*/*.parquet")))[0])
    action = np.asarray(t.column("action").to_pylist(), dtype=np.float64)
    np.testing.assert_allclose(stats["action"]["mean"], action.mean(0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(stats["action"]["std"], action.std(0), rtol=1e-9, atol=1e-12)
    span = action.max(0) - action.min(0)
    assert np.all(np.abs(np.asarray(stats["action"]["q10"]) - np.quantile(action, 0.1, axis=0)) <= span * 2e-3)


def test_label_statistics_agree_with_pandas(written):
    files = sorted(glob.glob(str(written / "data/*/*.parquet")))
    df = pd.concat([pd.read_parquet(f, columns=["side_effect", "side_effect.kind"]) for f in files])
    info = sidefx_json("dataset", "info", written)
    labels = info["labels"]
    assert labels["positive_frames"] == int(df["side_effect"].sum())
    for row in labels["by_kind"]:
        kid = ls.KINDS.index(row["kind"])
        assert row["frames"] == int((df["side_effect.kind"] == kid).sum()), row


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_sidefx_reads_lerobot_written_dataset(tmp_path, version):
    feats = ls.features()
    tasks, episodes = ls.make_episodes(n_episodes=3, seed=11)
    root = tmp_path / f"lerobot-{version}"
    writer = ls.write_v30 if version == "v3.0" else ls.write_v21
    total = writer(root, tasks, episodes, feats)
    report = sidefx_json("dataset", "validate", root)
    assert report["valid"], report["errors"]
    assert report["frames_checked"] == total
    info = sidefx_json("dataset", "info", root)
    assert info["codebase_version"] == version
    assert info["episodes"] == 3 and info["frames"] == total
    assert info["tasks"] == tasks
    positives = sum(int(fr["side_effect"][0]) for ep in episodes for fr in ep)
    assert info["labels"]["positive_frames"] == positives
    assert info["labels"]["by_kind"][3]["frames"] == positives
    for e, t in [(0, 0), (1, 7), (2, len(episodes[2]) - 1)]:
        got = sidefx_json("dataset", "frame", root, "--episode", e, "--frame", t)
        want = episodes[e][t]
        np.testing.assert_array_equal(np.float32(got["values"]["action"]), want["action"])
        np.testing.assert_array_equal(np.float32(got["values"]["observation.state"]), want["observation.state"])
        img = got["values"]["observation.images.cam"]
        assert (img["height"], img["width"]) == (40, 48)
        assert img["pixels_fnv1a64"] == fnv1a64(want["observation.images.cam"].tobytes())
        assert got["task"] == want["task"]
        assert got["timestamp"] == pytest.approx(t / 10, abs=1e-6)


def test_unlabeled_lerobot_dataset_reads_for_scoring(tmp_path):
    feats = ls.features(labels=False)
    tasks, episodes = ls.make_episodes(n_episodes=2, seed=5, labels=False)
    root = tmp_path / "unlabeled"
    ls.write_v30(root, tasks, episodes, feats)
    assert sidefx_json("dataset", "validate", root)["valid"]
    info = sidefx_json("dataset", "info", root)
    assert info["labels"] is None


def test_nan_in_lerobot_dataset_is_reported_with_episode_and_frame(tmp_path):
    feats = ls.features()
    tasks, episodes = ls.make_episodes(n_episodes=2, seed=2)
    episodes[1][4]["action"][2] = np.nan
    root = tmp_path / "nan"
    ls.write_v30(root, tasks, episodes, feats)
    p = sidefx("dataset", "validate", root, check=False)
    assert p.returncode != 0
    assert "episode 1, frame 4, field \"action\"" in p.stdout, p.stdout


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_sidefx_decodes_lerobot_written_videos(tmp_path, version):
    # Cameras as LeRobot records them: mp4 written by PyAV's SVT-AV1, in
    # v3.0 one file holding every episode at its offset.
    feats = ls.features(height=64, width=80, video=True)
    tasks, episodes = ls.make_episodes(n_episodes=3, seed=7, height=64, width=80, smooth=True)
    root = tmp_path / f"lerobot-video-{version}"
    writer = ls.write_v30 if version == "v3.0" else ls.write_v21
    total = writer(root, tasks, episodes, feats)
    report = sidefx_json("dataset", "validate", root)
    assert report["valid"], report["errors"]
    assert report["frames_checked"] == total
    key = "observation.images.cam"
    for e, t in [(0, 0), (1, 0), (1, 5), (2, len(episodes[2]) - 1)]:
        got = sidefx_json("dataset", "frame", root, "--episode", e, "--frame", t)["values"][key]
        assert (got["height"], got["width"]) == (64, 80)
        if version == "v3.0":
            before = sum(len(x) for x in episodes[:e])
            path, at = root / f"videos/{key}/chunk-000/file-000.mp4", (before + t) / 10
        else:
            path, at = root / f"videos/chunk-000/{key}/episode_{e:06d}.mp4", t / 10
        theirs = ls.decode_frame(path, at).reshape(-1, 3).mean(0)
        source = episodes[e][t][key].reshape(-1, 3).mean(0)
        # Same bitstream, two decoders and colour converters. FFmpeg's
        # swscale (behind PyAV's to_ndarray) comes out about one level
        # darker than the source; sidefx's conversion does not.
        np.testing.assert_allclose(got["mean"], theirs, atol=2.0)
        # And the frame is the source's, not its neighbour's.
        np.testing.assert_allclose(got["mean"], source, atol=4.0)


def test_sidefx_video_decodes_in_pyav_and_its_labels_open_in_datasets(tmp_path):
    rec = tmp_path / "rec"
    sidefx("dataset", "synth", "--out", rec, "--episodes", "3", "--seed", "4", "--resolution", "64", "--video")
    labels = tmp_path / "labels.json"
    sidefx("label", "export", rec, "--out", labels)
    file = json.loads(labels.read_text())
    for ep in file["episodes"]:
        ep["intervals"] = []
    file["episodes"][1]["intervals"] = [{"id": "x", "first": 2, "last": 6, "kind": "collision"}]
    labels.write_text(json.dumps(file))
    out = tmp_path / "labeled"
    sidefx("label", "apply", rec, labels, "--out", out)
    # The videos are the recording's, byte for byte, and PyAV decodes them
    # at the episode table's offsets.
    for mp4 in sorted(rec.glob("videos/**/*.mp4")):
        assert mp4.read_bytes() == (out / mp4.relative_to(rec)).read_bytes()
    eps = pq.read_table(glob.glob(str(out / "meta/episodes/*/*.parquet"))[0]).to_pandas()
    key = "observation.images.top"
    start = eps.loc[1, f"videos/{key}/from_timestamp"]
    path = out / f"videos/{key}/chunk-000/file-000.mp4"
    theirs = ls.decode_frame(path, start + 3 / 30).reshape(-1, 3).mean(0)
    ours = sidefx_json("dataset", "frame", out, "--episode", 1, "--frame", 3)["values"][key]["mean"]
    np.testing.assert_allclose(ours, theirs, atol=2.0)
    # Hugging Face datasets reads the new label columns with their types.
    files = sorted(glob.glob(str(out / "data/*/*.parquet")))
    ds = datasets.load_dataset("parquet", data_files=files, split="train")
    assert ds.features["side_effect"].dtype == "bool"
    assert ds.features["side_effect.kind"].dtype == "int64"
    df = ds.to_pandas()
    one = df[df.episode_index == 1]
    assert one.side_effect.sum() == 5 and (one["side_effect.kind"][one.side_effect] == 4).all()
    assert df[df.episode_index != 1].side_effect.sum() == 0
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"][key]["dtype"] == "video"
    assert info["features"]["side_effect.kind"]["names"]["4"] == "collision"
