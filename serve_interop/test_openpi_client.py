"""`sidefx serve` driven by the real `openpi-client` (0.1.2 from PyPI), as a
robot would: metadata on connect, scoring round trips, the gate in front
of `sidefx serve --policy`, a key map with openpi's LIBERO names, and an
error that ends one client's connection and no other's.

The models are trained for two steps on a small synthetic dataset: the
wire is under test here, not their accuracy.
"""

import json
import os
import subprocess
import urllib.request

import numpy as np
import pytest
from openpi_client import websocket_client_policy

SIDEFX = os.environ.get("SIDEFX_BIN", "target/debug/sidefx")
CAMERAS = ["observation.images.top", "observation.images.front"]


def sidefx(*args, cwd):
    subprocess.run([SIDEFX, *args], cwd=cwd, check=True, capture_output=True)


class Server:
    """A `sidefx serve` process on a free loopback port."""

    def __init__(self, *args, cwd):
        self.proc = subprocess.Popen(
            [SIDEFX, "serve", "--port", "0", *args],
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = self.proc.stdout.readline()
        if not line.startswith("serving"):
            self.proc.kill()
            raise RuntimeError(f"sidefx serve did not start: {line}{self.proc.stderr.read()}")
        self.url = line.split(" on ")[1].split()[0]
        self.port = int(self.url.rsplit(":", 1)[1])

    def client(self, **kw):
        return websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=self.port, **kw)

    def stop(self):
        self.proc.terminate()
        try:
            code = self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        log = self.proc.stderr.read()
        assert code == 0, f"exit {code} after SIGTERM:\n{log}"
        return log


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("serve")
    sidefx("dataset", "synth", "--out", "ds", "--episodes", "6", "--resolution", "32", cwd=d)
    common = ["--data", "ds", "--config", "tiny", "--steps", "2", "--batch", "4", "--eval-every", "2", "--held-out", "2"]
    sidefx("train", *common, "--min-val-chunks", "0", "--out", "critic", cwd=d)
    sidefx("policy", "train", *common, "--out", "policy", cwd=d)
    return d


def observation(rng, prompt="move the block", state_dtype=np.float32):
    obs = {cam: rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for cam in CAMERAS}
    obs["observation.state"] = rng.normal(size=7).astype(state_dtype)
    obs["prompt"] = prompt
    return obs


def test_the_critic_scores_candidates_for_the_real_client(runs):
    srv = Server("--critic", "critic", cwd=runs)
    try:
        client = srv.client()
        meta = client.get_server_metadata()
        assert meta["sidefx"]["role"] == "critic"
        h = meta["sidefx"]["model"]["horizon"]
        assert meta["sidefx"]["model"]["cameras"] == CAMERAS
        rng = np.random.default_rng(0)
        obs = observation(rng)
        obs["actions"] = rng.normal(size=(3, h, 7)).astype(np.float32)
        out = client.infer(obs)
        assert out["scores"].shape == (3, h) and out["scores"].dtype == np.float32
        assert np.all((out["scores"] >= 0) & (out["scores"] <= 1))
        assert out["risky"].dtype == np.bool_ and out["risky"].shape == (3,)
        assert out["first_risky_step"].dtype == np.int64
        np.testing.assert_allclose(out["chunk_scores"], out["scores"].max(axis=1), rtol=1e-6)
        assert out["safest"] == int(np.argmin(out["chunk_scores"]))
        assert out["server_timing"]["infer_ms"] > 0
        # the same request again: the same scores; timing of the last round trip
        again = client.infer(obs)
        np.testing.assert_array_equal(again["scores"], out["scores"])
        assert again["server_timing"]["prev_total_ms"] > 0
        # a shorter float64 chunk [H', D] is one candidate; its padding is not judged
        obs["actions"] = rng.normal(size=(5, 7))
        one = client.infer(obs)
        assert one["scores"].shape == (1, h)
        assert one["chunk_scores"][0] == pytest.approx(float(one["scores"][0, :5].max()), rel=1e-6)
        with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/healthz") as r:
            assert r.status == 200 and r.read() == b"OK\n"
    finally:
        log = srv.stop()
    assert "judged 3 candidates" in log


def test_an_error_ends_one_connection_and_the_other_client_goes_on(runs):
    srv = Server("--critic", "critic", cwd=runs)
    try:
        steady, broken = srv.client(), srv.client()
        h = steady.get_server_metadata()["sidefx"]["model"]["horizon"]
        rng = np.random.default_rng(1)
        good = observation(rng)
        good["actions"] = np.zeros((1, h, 7), np.float32)
        steady.infer(good)
        bad = dict(good)
        del bad["prompt"]
        with pytest.raises(RuntimeError, match="`prompt`: missing"):
            broken.infer(bad)
        nan = dict(good)
        nan["actions"] = np.full((1, h, 7), np.nan, np.float32)
        with pytest.raises(RuntimeError, match="not a finite number"):
            srv.client().infer(nan)
        wrong = dict(good)
        wrong["observation.images.top"] = good["observation.images.top"].astype(np.float32)
        with pytest.raises(RuntimeError, match="uint8"):
            srv.client().infer(wrong)
        assert steady.infer(good)["scores"].shape == (1, h)
    finally:
        srv.stop()


def test_a_libero_style_key_map_and_chw_images(runs):
    keys = {
        "cameras": {CAMERAS[0]: "observation/image", CAMERAS[1]: ["images", "wrist"]},
        "state": "observation/state",
        "prompt": "prompt",
        "candidates": "candidates",
    }
    (runs / "robot.json").write_text(json.dumps(keys))
    srv = Server("--critic", "critic", "--keys", "robot.json", cwd=runs)
    try:
        client = srv.client()
        h = client.get_server_metadata()["sidefx"]["model"]["horizon"]
        rng = np.random.default_rng(2)
        hwc = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
        obs = {
            "observation/image": hwc,
            "images": {"wrist": np.ascontiguousarray(hwc.transpose(2, 0, 1))},
            "observation/state": rng.normal(size=7),
            "prompt": "put the red block in the zone",
            "candidates": rng.normal(size=(2, h, 7)).astype(np.float32),
        }
        out = client.infer(obs)
        assert out["scores"].shape == (2, h)
        # the same picture as HWC on both cameras scores the same
        obs["images"]["wrist"] = hwc
        np.testing.assert_array_equal(client.infer(obs)["scores"], out["scores"])
    finally:
        srv.stop()


def test_the_gate_in_front_of_the_policy_server(runs):
    policy = Server("--policy", "policy", cwd=runs)
    gate = None
    try:
        # the policy alone is an openpi policy server
        direct = policy.client()
        assert direct.get_server_metadata()["sidefx"]["role"] == "policy"
        rng = np.random.default_rng(3)
        obs = observation(rng)
        chunk = direct.infer(obs)["actions"]
        h = chunk.shape[0]
        assert chunk.shape == (h, 7) and np.all(np.isfinite(chunk))

        gate = Server("--critic", "critic", "--upstream", policy.url, "--candidates", "3", "--min-prefix", "5", cwd=runs)
        client = gate.client()
        meta = client.get_server_metadata()["sidefx"]
        assert meta["role"] == "gate" and meta["gate"]["candidates"] == 3 and meta["upstream"] == policy.url
        for _ in range(3):
            out = client.infer(observation(rng))
            s = out["sidefx"]
            assert s["decision"] in ("execute", "truncate", "defer")
            n = 3 * s["rounds"]
            assert s["scores"].shape == (n, h)
            if s["decision"] == "execute":
                assert out["actions"].shape == (h, 7)
                assert not s["risky"][s["candidate"]]
            elif s["decision"] == "truncate":
                assert out["actions"].shape == (s["steps"], 7) and s["steps"] >= 5
            else:
                assert "actions" not in out and out["defer"] is True and out["reason"]
            # the upstream's own fields pass through
            assert "policy_timing" in out
    finally:
        if gate:
            log = gate.stop()
            assert "after 3 candidates" in log or "after 6 candidates" in log
        policy.stop()
