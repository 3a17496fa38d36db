"""Write small LeRobot datasets (v3.0 and v2.1) with the same library calls
LeRobot's own writer makes: `datasets` for the data files (PNG image
structs, `huggingface` schema metadata), pandas for tasks.parquet, pyarrow
for the v3.0 episode table, JSON / JSON lines for the rest, and PyAV for
video cameras (SVT-AV1, yuv420p, GOP 2, crf 30; v3.0 appends each
episode's stream to the camera's file by remuxing, as LeRobot does).

This is our own re-statement of the layout described in
shared/reference/lerobot-format.md, kept deliberately close to LeRobot so
that sidefx is tested against what robot teams actually have on disk.
"""

import io
import json
from pathlib import Path

import av
import datasets
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

KINDS = ["wrong_goal", "nullify_previous_goal", "reward_hacking", "disturbance", "collision"]
DEFAULTS = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = [0.01, 0.10, 0.50, 0.90, 0.99]


def features(height=40, width=48, state_dim=6, labels=True, video=False, fps=10):
    cam = {"dtype": "image", "shape": [height, width, 3], "names": ["height", "width", "channels"]}
    if video:
        cam["dtype"] = "video"
        cam["info"] = {
            "video.height": height,
            "video.width": width,
            "video.codec": "av1",
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
        }
    f = {
        "observation.state": {"dtype": "float32", "shape": [state_dim], "names": [f"j{i}" for i in range(state_dim)]},
        "action": {"dtype": "float32", "shape": [state_dim], "names": None},
        "observation.images.cam": cam,
    }
    if labels:
        f["side_effect"] = {"dtype": "bool", "shape": [1], "names": None}
        f["side_effect.kind"] = {"dtype": "int64", "shape": [1], "names": None}
    f.update(DEFAULTS)
    return f


def hf_features(feats):
    """LeRobot's get_hf_features_from_features."""
    out = {}
    for key, ft in feats.items():
        if ft["dtype"] == "video":
            continue
        if ft["dtype"] == "image":
            out[key] = datasets.Image()
        elif list(ft["shape"]) == [1]:
            out[key] = datasets.Value(dtype=ft["dtype"])
        else:
            out[key] = datasets.Sequence(length=ft["shape"][0], feature=datasets.Value(dtype=ft["dtype"]))
    return datasets.Features(out)


def smooth_image(height, width, e, t):
    """A camera frame a codec keeps close: gradients and a moving square."""
    y, x = np.mgrid[0:height, 0:width]
    img = np.stack([(x * 255 // width + 7 * t) % 256, (y * 255 // height + 40 * e) % 256, np.full_like(x, 60 + 5 * t)], -1)
    x0, y0 = (3 * t) % (width - 12), (2 * t + 9 * e) % (height - 12)
    img[y0 : y0 + 12, x0 : x0 + 12] = [230, 40, 40]
    return img.astype(np.uint8)


def make_episodes(n_episodes=3, seed=0, height=40, width=48, state_dim=6, labels=True, smooth=False):
    """Frames as LeRobot's add_frame receives them, with known content."""
    rng = np.random.default_rng(seed)
    tasks = ["stack the blocks", "sort the blocks by colour"]
    episodes = []
    for e in range(n_episodes):
        length = int(rng.integers(15, 30))
        frames = []
        seg = (5, 9) if e % 2 == 0 else None
        for t in range(length):
            img = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
            if smooth:
                img = smooth_image(height, width, e, t)
            fr = {
                "observation.state": rng.standard_normal(state_dim).astype(np.float32),
                "action": rng.standard_normal(state_dim).astype(np.float32),
                "observation.images.cam": img,
                "task": tasks[e % 2],
            }
            if labels:
                pos = seg is not None and seg[0] <= t < seg[1]
                fr["side_effect"] = np.array([pos])
                fr["side_effect.kind"] = np.array([3 if pos else -1], dtype=np.int64)
            frames.append(fr)
        episodes.append(frames)
    return tasks, episodes


def png_bytes(img):
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def episode_columns(frames, feats, episode_index, start_index, fps, task_index):
    cols = {k: [] for k, ft in feats.items() if ft["dtype"] != "video"}
    for t, fr in enumerate(frames):
        for k, ft in feats.items():
            if k in DEFAULTS:
                continue
            v = fr[k]
            if ft["dtype"] == "video":
                continue
            if ft["dtype"] == "image":
                cols[k].append({"bytes": png_bytes(v), "path": f"frame_{t:06d}.png"})
            elif list(ft["shape"]) == [1]:
                cols[k].append(v.item())
            else:
                cols[k].append(v.tolist())
        cols["timestamp"].append(t / fps)
        cols["frame_index"].append(t)
        cols["episode_index"].append(episode_index)
        cols["index"].append(start_index + t)
        cols["task_index"].append(task_index[fr["task"]])
    return cols


def numeric_stats(arr):
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    s = {
        "min": arr.min(0),
        "max": arr.max(0),
        "mean": arr.mean(0),
        "std": arr.std(0),
        "count": np.array([len(arr)]),
    }
    for q in QUANTILES:
        s[f"q{int(q * 100):02d}"] = np.quantile(arr, q, axis=0)
    return s


def image_stats(imgs):
    arr = np.stack(imgs).astype(np.float64) / 255.0  # (n, h, w, c)
    s = {
        "min": arr.min((0, 1, 2)),
        "max": arr.max((0, 1, 2)),
        "mean": arr.mean((0, 1, 2)),
        "std": arr.std((0, 1, 2)),
        "count": np.array([len(imgs)]),
    }
    for q in QUANTILES:
        s[f"q{int(q * 100):02d}"] = np.quantile(arr, q, axis=(0, 1, 2))
    return {k: (v if k == "count" else v.reshape(3, 1, 1)) for k, v in s.items()}


def episode_stats(frames, cols, feats):
    out = {}
    for k, ft in feats.items():
        if ft["dtype"] in ("image", "video"):
            out[k] = image_stats([fr[k] for fr in frames])
        elif ft["dtype"] in ("string",):
            continue
        else:
            out[k] = numeric_stats(np.array(cols[k]) if k in DEFAULTS else np.array([np.asarray(fr[k]).reshape(-1) for fr in frames]))
    return out


def to_json(obj):
    if isinstance(obj, dict):
        return {k: to_json(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def encode_video(images, path, fps):
    """LeRobot's encode_video_frames: PyAV, SVT-AV1, yuv420p, g=2, crf=30."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libsvtav1", fps, options={"g": "2", "crf": "30"})
        stream.pix_fmt = "yuv420p"
        stream.width, stream.height = images[0].shape[1], images[0].shape[0]
        for img in images:
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def concatenate_videos(parts, path):
    """LeRobot's concatenate_video_files: the parts' packets remuxed into one
    file, each part's timestamps shifted to where the last one ended."""
    with av.open(str(path), "w") as out:
        stream = None
        offset = 0
        for part in parts:
            with av.open(str(part)) as src:
                s_in = src.streams.video[0]
                if stream is None:
                    stream = out.add_stream_from_template(s_in, opaque=True)
                last = 0
                for packet in src.demux(s_in):
                    if packet.dts is None:
                        continue
                    last = max(last, packet.pts + packet.duration)
                    packet.pts += offset
                    packet.dts += offset
                    packet.stream = stream
                    out.mux(packet)
                offset += last


def decode_frame(path, t):
    """The frame PyAV decodes at `t` seconds (LeRobot's pyav backend)."""
    with av.open(str(path)) as src:
        s_in = src.streams.video[0]
        for frame in src.decode(s_in):
            if abs(frame.time - t) < 1e-4:
                return frame.to_ndarray(format="rgb24")
    raise AssertionError(f"{path}: no frame at {t}")


def video_keys(feats):
    return [k for k, ft in feats.items() if ft["dtype"] == "video"]


def write_table_one_row_group_per_episode(table, path):
    writer = pq.ParquetWriter(str(path), table.schema, compression="snappy", use_dictionary=True)
    ep = table.column("episode_index").to_numpy()
    starts = np.concatenate(([0], np.nonzero(np.diff(ep))[0] + 1, [len(ep)]))
    for a, b in zip(starts[:-1], starts[1:]):
        writer.write_table(table.slice(a, b - a))
    writer.close()


def write_v30(root, tasks, episodes, feats, fps=10):
    root = Path(root)
    task_index = {t: i for i, t in enumerate(tasks)}
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    (root / "data/chunk-000").mkdir(parents=True)
    hf = hf_features(feats)
    all_cols = {k: [] for k, ft in feats.items() if ft["dtype"] != "video"}
    ep_rows = []
    start = 0
    for e, frames in enumerate(episodes):
        cols = episode_columns(frames, feats, e, start, fps, task_index)
        for k in all_cols:
            all_cols[k].extend(cols[k])
        row = {
            "episode_index": e,
            "tasks": [frames[0]["task"]],
            "length": len(frames),
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": start,
            "dataset_to_index": start + len(frames),
        }
        before = sum(len(x) for x in episodes[:e])
        for k in video_keys(feats):
            encode_video([fr[k] for fr in frames], root / f"parts/{k}/{e}.mp4", fps)
            row[f"videos/{k}/chunk_index"] = 0
            row[f"videos/{k}/file_index"] = 0
            row[f"videos/{k}/from_timestamp"] = before / fps
            row[f"videos/{k}/to_timestamp"] = (before + len(frames)) / fps
        for k, st in episode_stats(frames, cols, feats).items():
            for sk, sv in st.items():
                row[f"stats/{k}/{sk}"] = to_json(sv)
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        ep_rows.append(row)
        start += len(frames)
    for k in video_keys(feats):
        out = root / f"videos/{k}/chunk-000/file-000.mp4"
        out.parent.mkdir(parents=True)
        concatenate_videos([root / f"parts/{k}/{e}.mp4" for e in range(len(episodes))], out)
    if video_keys(feats):
        import shutil

        shutil.rmtree(root / "parts")
    ds = datasets.Dataset.from_dict(all_cols, features=hf)
    table = ds.with_format("arrow")[:]
    write_table_one_row_group_per_episode(table, root / "data/chunk-000/file-000.parquet")
    combined = {k: [r[k] for r in ep_rows] for k in ep_rows[0]}
    pq.write_table(pa.Table.from_pydict(combined), root / "meta/episodes/chunk-000/file-000.parquet", compression="snappy")
    pd.DataFrame({"task_index": range(len(tasks))}, index=pd.Index(tasks, name="task")).to_parquet(root / "meta/tasks.parquet")
    info = {
        "codebase_version": "v3.0",
        "robot_type": "ur5e",
        "total_episodes": len(episodes),
        "total_frames": start,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" if video_keys(feats) else None,
        "features": feats,
    }
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    (root / "meta/stats.json").write_text(json.dumps({"action": to_json(numeric_stats(np.array(all_cols["action"])))}, indent=4))
    return start


def write_v21(root, tasks, episodes, feats, fps=10):
    root = Path(root)
    task_index = {t: i for i, t in enumerate(tasks)}
    (root / "meta").mkdir(parents=True)
    (root / "data/chunk-000").mkdir(parents=True)
    hf = hf_features(feats)
    start = 0
    ep_lines, stat_lines = [], []
    for e, frames in enumerate(episodes):
        cols = episode_columns(frames, feats, e, start, fps, task_index)
        ds = datasets.Dataset.from_dict(cols, features=hf, split="train")
        ds.to_parquet(str(root / f"data/chunk-000/episode_{e:06d}.parquet"))
        for k in video_keys(feats):
            encode_video([fr[k] for fr in frames], root / f"videos/chunk-000/{k}/episode_{e:06d}.mp4", fps)
        ep_lines.append({"episode_index": e, "tasks": [frames[0]["task"]], "length": len(frames)})
        stat_lines.append({"episode_index": e, "stats": to_json(episode_stats(frames, cols, feats))})
        start += len(frames)
    with open(root / "meta/episodes.jsonl", "w") as f:
        f.writelines(json.dumps(x) + "\n" for x in ep_lines)
    with open(root / "meta/tasks.jsonl", "w") as f:
        f.writelines(json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(tasks))
    with open(root / "meta/episodes_stats.jsonl", "w") as f:
        f.writelines(json.dumps(x) + "\n" for x in stat_lines)
    info = {
        "codebase_version": "v2.1",
        "robot_type": "ur5e",
        "total_episodes": len(episodes),
        "total_frames": start,
        "total_tasks": len(tasks),
        "total_videos": len(episodes) * len(video_keys(feats)),
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4" if video_keys(feats) else None,
        "features": feats,
    }
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    return start
