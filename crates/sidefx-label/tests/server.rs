//! The labeling server over HTTP: its answers, its errors, and the label
//! file under edits from two tabs at once.

use sidefx_dataset::WriterConfig;
use sidefx_dataset::label_file::LabelFile;
use sidefx_dataset::synthetic::SyntheticConfig;
use sidefx_label::{LabelConfig, LabelServer};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::sync::Arc;

fn request(addr: SocketAddr, method: &str, path: &str, body: &str) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: test\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a header");
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    (status, raw[split + 4..].to_vec())
}

fn json(addr: SocketAddr, method: &str, path: &str, body: &str) -> (u16, serde_json::Value) {
    let (status, bytes) = request(addr, method, path, body);
    (status, serde_json::from_slice(&bytes).unwrap())
}

fn serve(
    dir: &Path,
) -> (
    Arc<LabelServer>,
    std::thread::JoinHandle<()>,
    std::path::PathBuf,
) {
    let root = dir.join("rec");
    SyntheticConfig {
        episodes: 3,
        min_len: 20,
        max_len: 30,
        image_height: 16,
        image_width: 16,
        seed: 1,
        ..SyntheticConfig::default()
    }
    .write(&root, WriterConfig::default(), &mut |_| {})
    .unwrap();
    let labels = dir.join("labels.json");
    let cfg = LabelConfig {
        dataset: root,
        labels: labels.clone(),
        critic: None,
        stride: 5,
        addr: "127.0.0.1:0".parse().unwrap(),
        user: Some("ana".into()),
        device: sidefx_critic::burn::tensor::Device::flex(),
    };
    let server = Arc::new(LabelServer::bind(&cfg).unwrap());
    let s = server.clone();
    let handle = std::thread::spawn(move || s.run(3));
    (server, handle, labels)
}

fn put(id: &str, first: u64, last: u64, kind: &str) -> String {
    serde_json::json!({"op": "put", "interval": {"id": id, "first": first, "last": last, "kind": kind}}).to_string()
}

#[test]
fn the_page_its_frames_and_its_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (server, handle, labels) = serve(dir.path());
    let addr = server.addr();
    // The label file was made from the dataset's own labels.
    let file = LabelFile::read(&labels).unwrap();
    assert!(file.episodes.iter().all(|e| e.reviewed));
    let (status, page) = request(addr, "GET", "/", "");
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&page).contains("sidefx label"));
    let (_, ds) = json(addr, "GET", "/api/dataset", "");
    assert_eq!(ds["episodes"].as_array().unwrap().len(), 3);
    assert_eq!(ds["kinds"][3]["name"], "disturbance");
    assert!(
        ds["kinds"][3]["definition"]
            .as_str()
            .unwrap()
            .contains("task-irrelevant")
    );
    let (status, png) = request(addr, "GET", "/api/frame/1/4/observation.images.top", "");
    assert_eq!(status, 200);
    assert!(png.starts_with(b"\x89PNG"));
    // Bad requests are answered with an error that says what is wrong,
    // and the server goes on serving.
    for (method, path, body, want) in [
        (
            "GET",
            "/api/frame/7/0/observation.images.top",
            "",
            "episode \"7\" does not exist",
        ),
        (
            "GET",
            "/api/frame/1/0/observation.images.side",
            "",
            "not a camera",
        ),
        (
            "GET",
            "/api/frame/1/999/observation.images.top",
            "",
            "frames",
        ),
        (
            "POST",
            "/api/episode/0/edit",
            "{\"op\": \"fly\"}",
            "not an edit",
        ),
        (
            "POST",
            "/api/episode/0/edit",
            &put("x", 5, 900, "collision"),
            "outside",
        ),
        (
            "POST",
            "/api/episode/0/edit",
            &put("x", 5, 6, "spill"),
            "spill",
        ),
        ("GET", "/api/scores/0", "", "no critic"),
        ("GET", "/nowhere", "", "no such page"),
    ] {
        let (status, v) = json(addr, method, path, body);
        assert!(status >= 400, "{path}: {status}");
        assert!(v["error"].as_str().unwrap().contains(want), "{path}: {v}");
    }
    let (status, _) = json(addr, "GET", "/api/episode/2", "");
    assert_eq!(status, 200);
    // Nothing the bad edits asked for reached the file.
    assert_eq!(LabelFile::read(&labels).unwrap(), file);
    server.stop();
    handle.join().unwrap();
}

#[test]
fn two_tabs_edit_one_file_and_each_keeps_its_intervals() {
    let dir = tempfile::tempdir().unwrap();
    let (server, handle, labels) = serve(dir.path());
    let addr = server.addr();
    // Episode 1 from a clean slate.
    let (_, ep) = json(addr, "GET", "/api/episode/1", "");
    for iv in ep["labels"]["intervals"].as_array().unwrap() {
        let del = serde_json::json!({"op": "delete", "id": iv["id"]}).to_string();
        assert_eq!(json(addr, "POST", "/api/episode/1/edit", &del).0, 200);
    }
    // Two tabs, each adding and changing its own intervals at once.
    let tabs: Vec<_> = ["a", "b"]
        .into_iter()
        .enumerate()
        .map(|(t, tab)| {
            std::thread::spawn(move || {
                for k in 0..6u64 {
                    let id = format!("{tab}{k}");
                    let first = t as u64 * 10 + k;
                    let (s, _) = json(
                        addr,
                        "POST",
                        "/api/episode/1/edit",
                        &put(&id, first, first, "collision"),
                    );
                    assert_eq!(s, 200);
                }
            })
        })
        .collect();
    for t in tabs {
        t.join().unwrap();
    }
    let file = LabelFile::read(&labels).unwrap();
    let ids: Vec<&str> = file.episodes[1]
        .intervals
        .iter()
        .map(|i| i.id.as_str())
        .collect();
    assert_eq!(ids.len(), 12, "{ids:?}");
    // The same interval from both: the last write wins, the rest stays.
    json(
        addr,
        "POST",
        "/api/episode/1/edit",
        &put("a0", 0, 0, "disturbance"),
    );
    let (_, saved) = json(
        addr,
        "POST",
        "/api/episode/1/edit",
        &put("a0", 0, 0, "wrong_goal"),
    );
    let a0: Vec<_> = saved["intervals"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["id"] == "a0")
        .collect();
    assert_eq!(a0.len(), 1);
    assert_eq!(
        (a0[0]["first"].as_u64(), a0[0]["kind"].as_str()),
        (Some(0), Some("wrong_goal"))
    );
    assert_eq!(a0[0]["labeled_by"], "ana");
    assert_eq!(saved["intervals"].as_array().unwrap().len(), 12);
    // Review marks and deletions are edits like the others.
    let (_, r) = json(
        addr,
        "POST",
        "/api/episode/1/edit",
        r#"{"op": "review", "reviewed": false}"#,
    );
    assert_eq!(r["reviewed"], false);
    let file = LabelFile::read(&labels).unwrap();
    assert!(!file.episodes[1].reviewed && file.episodes[0].reviewed);
    // No temporary file is left beside the labels.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains("partial")), "{names:?}");
    server.stop();
    handle.join().unwrap();
}
