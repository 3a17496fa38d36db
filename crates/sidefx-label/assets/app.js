// The labeling page: everything it shows comes from the server's JSON and
// PNG frames; every edit is one request naming one interval, answered with
// the episode's labels as saved.
"use strict";

const KIND_COLORS = ["#d1495b", "#8e44ad", "#e67e22", "#2e86de", "#16a085"];
const UNKNOWN_COLOR = "#7f8c8d";
const S = {
  ds: null, ep: null, labels: null, frame: 0, playing: false, kind: 3,
  mark: null, selected: null, scores: null, undo: [], cache: new Map(), drawn: -1,
};
const $ = (id) => document.getElementById(id);

async function api(path, opts) {
  const r = await fetch(path, opts);
  const body = await r.json();
  if (!r.ok) throw new Error(body.error || r.statusText);
  return body;
}

function status(text, cls) {
  const el = $("save-status");
  el.textContent = text;
  el.className = "status " + (cls || "");
}

function kindName(k) { return k === null ? "unknown" : k; }
function kindColor(name) {
  const i = S.ds.kinds.findIndex((k) => k.name === name);
  return i < 0 ? UNKNOWN_COLOR : KIND_COLORS[i % KIND_COLORS.length];
}
function currentKindName() { return S.kind === null ? null : S.ds.kinds[S.kind].name; }

// ---- episodes ---------------------------------------------------------------

function renderEpisodes() {
  const list = $("episodes");
  const q = $("filter").value.trim().toLowerCase();
  list.innerHTML = "";
  let reviewed = 0;
  for (const e of S.ds.episodes) {
    if (e.reviewed) reviewed++;
    const text = `${e.index} ${e.task || ""}`.toLowerCase();
    if (q && !text.includes(q)) continue;
    const li = document.createElement("li");
    li.dataset.episode = e.index;
    li.className = (e.reviewed ? "reviewed " : "") + (S.ep && S.ep.index === e.index ? "current" : "");
    li.innerHTML = `<span class="num">#${e.index}</span><span class="meta">${e.length} fr · ${e.intervals} marked</span>`;
    li.title = e.task || "";
    li.onclick = () => openEpisode(e.index);
    list.appendChild(li);
  }
  const n = S.ds.episodes.length;
  $("progress-text").textContent = `${reviewed} of ${n} episodes reviewed`;
  $("progress-fill").style.width = `${(100 * reviewed) / Math.max(n, 1)}%`;
}

async function openEpisode(index) {
  S.playing = false;
  S.ep = await api(`/api/episode/${index}`);
  S.labels = S.ep.labels;
  S.frame = 0; S.mark = null; S.selected = null; S.scores = null; S.drawn = -1;
  S.cache.clear();
  $("instruction").textContent = S.ep.tasks.length ? `Task: ${S.ep.tasks.join(" / ")}` : "";
  $("cameras").innerHTML = "";
  for (const cam of S.ds.cameras) {
    const fig = document.createElement("figure");
    const c = document.createElement("canvas");
    c.dataset.camera = cam;
    fig.appendChild(c);
    const cap = document.createElement("figcaption");
    cap.textContent = cam;
    fig.appendChild(cap);
    $("cameras").appendChild(fig);
  }
  renderEpisodes();
  renderLabels();
  await showFrame(0);
  if (S.ds.critic) {
    status("scoring with the critic…", "saving");
    try {
      const s = await api(`/api/scores/${index}`);
      if (S.ep.index === index) { S.scores = s.scores; drawTimeline(); }
      status("ready", "saved");
    } catch (e) { status(`critic: ${e.message}`, "error"); }
  }
}

function episodeSummary() {
  const e = S.ds.episodes[S.ep.index];
  e.reviewed = S.labels.reviewed;
  e.intervals = S.labels.intervals.length;
  renderEpisodes();
}

// ---- frames -------------------------------------------------------------------

function loadFrame(f) {
  const key = f;
  if (S.cache.has(key)) return S.cache.get(key);
  const p = Promise.all(S.ds.cameras.map((cam) => new Promise((ok, fail) => {
    const img = new Image();
    img.onload = () => ok(img);
    img.onerror = () => fail(new Error(`frame ${f} of ${cam} did not load`));
    img.src = `/api/frame/${S.ep.index}/${f}/${encodeURIComponent(cam)}`;
  })));
  S.cache.set(key, p);
  if (S.cache.size > 400) S.cache.delete(S.cache.keys().next().value);
  return p;
}

async function showFrame(f) {
  const len = S.ep.length;
  f = Math.max(0, Math.min(len - 1, f));
  S.frame = f;
  updateFrameLabel();
  drawTimeline();
  let imgs;
  try { imgs = await loadFrame(f); } catch (e) { status(e.message, "error"); return; }
  if (S.frame !== f) return; // a later frame was asked for meanwhile
  const canvases = $("cameras").querySelectorAll("canvas");
  imgs.forEach((img, i) => {
    const c = canvases[i];
    const scale = Math.max(1, Math.floor(320 / img.width));
    if (c.width !== img.width * scale) { c.width = img.width * scale; c.height = img.height * scale; }
    const ctx = c.getContext("2d");
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(img, 0, 0, c.width, c.height);
  });
  S.drawn = f;
  for (let k = 1; k <= 8 && f + k < len; k++) loadFrame(f + k).catch(() => {});
}

function updateFrameLabel() {
  const t = (S.frame / S.ep.fps).toFixed(2);
  $("frame-label").textContent = `frame ${S.frame} / ${S.ep.length - 1} · ${t} s`;
  $("frame-label").dataset.frame = S.frame;
  $("kind-label").textContent = `kind: ${kindName(currentKindName())}`;
  $("mark-label").textContent = S.mark === null ? "" : `start marked at frame ${S.mark}`;
  $("play").textContent = S.playing ? "⏸" : "▶";
}

let lastTick = 0;
function tick(now) {
  if (S.playing && S.ep) {
    const speed = parseFloat($("speed").value);
    if (now - lastTick >= 1000 / (S.ep.fps * speed) && S.drawn === S.frame) {
      lastTick = now;
      if (S.frame >= S.ep.length - 1) { S.playing = false; updateFrameLabel(); }
      else showFrame(S.frame + 1);
    }
  }
  requestAnimationFrame(tick);
}

// ---- timeline -----------------------------------------------------------------

const PAD = { left: 44, right: 12, top: 8, bands: 34, gap: 10, bottom: 22 };

function timelineGeometry() {
  const c = $("timeline");
  const w = c.clientWidth;
  if (c.width !== w) c.width = w;
  const x = (f) => PAD.left + (f / Math.max(1, S.ep.length - 1)) * (w - PAD.left - PAD.right);
  const fAt = (px) => Math.round(((px - PAD.left) / (w - PAD.left - PAD.right)) * (S.ep.length - 1));
  return { c, w, h: c.height, x, fAt };
}

function niceStep(n) {
  const raw = n / 10;
  const p = Math.pow(10, Math.floor(Math.log10(Math.max(raw, 1))));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

function drawTimeline() {
  if (!S.ep) return;
  const { c, w, h, x } = timelineGeometry();
  const ctx = c.getContext("2d");
  ctx.clearRect(0, 0, w, h);
  ctx.font = "11px system-ui, sans-serif";
  const bandTop = PAD.top, bandH = PAD.bands;
  const plotTop = bandTop + bandH + PAD.gap, plotBottom = h - PAD.bottom;
  // labeled intervals
  ctx.fillStyle = "#f0f1f4"; ctx.fillRect(PAD.left, bandTop, w - PAD.left - PAD.right, bandH);
  for (const iv of S.labels.intervals) {
    ctx.fillStyle = kindColor(iv.kind);
    ctx.globalAlpha = S.selected === iv.id ? 1 : 0.75;
    const x0 = x(iv.first) - 1, x1 = x(iv.last) + 1;
    ctx.fillRect(x0, bandTop, Math.max(2, x1 - x0), bandH);
    ctx.globalAlpha = 1;
    if (S.selected === iv.id) { ctx.strokeStyle = "#000"; ctx.strokeRect(x0, bandTop, Math.max(2, x1 - x0), bandH); }
  }
  if (S.mark !== null) {
    ctx.fillStyle = "rgba(179,92,0,0.35)";
    const a = Math.min(S.mark, S.frame), b = Math.max(S.mark, S.frame);
    ctx.fillRect(x(a), bandTop, Math.max(2, x(b) - x(a)), bandH);
  }
  ctx.fillStyle = "#445"; ctx.textAlign = "right";
  ctx.fillText("labels", PAD.left - 4, bandTop + bandH / 2 + 4);
  // critic score axis and curve
  ctx.strokeStyle = "#c9ccd3"; ctx.lineWidth = 1;
  ctx.strokeRect(PAD.left, plotTop, w - PAD.left - PAD.right, plotBottom - plotTop);
  const y = (s) => plotBottom - s * (plotBottom - plotTop);
  ctx.fillStyle = "#445";
  for (const s of [0, 0.5, 1]) ctx.fillText(s.toFixed(1), PAD.left - 4, y(s) + 4);
  ctx.save(); ctx.translate(10, (plotTop + plotBottom) / 2); ctx.rotate(-Math.PI / 2);
  ctx.textAlign = "center"; ctx.fillText("score", 0, 0); ctx.restore();
  ctx.setLineDash([4, 3]); ctx.beginPath(); ctx.moveTo(PAD.left, y(0.5)); ctx.lineTo(w - PAD.right, y(0.5)); ctx.stroke(); ctx.setLineDash([]);
  if (S.scores) {
    ctx.strokeStyle = "#111"; ctx.lineWidth = 1.5; ctx.beginPath();
    S.scores.forEach((s, f) => (f ? ctx.lineTo(x(f), y(s)) : ctx.moveTo(x(f), y(s))));
    ctx.stroke();
  } else {
    ctx.textAlign = "center"; ctx.fillStyle = "#99a";
    ctx.fillText(S.ds.critic ? "scoring…" : "no critic (start with --critic RUN to see its scores)", (PAD.left + w) / 2, (plotTop + plotBottom) / 2);
  }
  // frame axis
  ctx.fillStyle = "#445"; ctx.textAlign = "center"; ctx.strokeStyle = "#889";
  const step = niceStep(S.ep.length);
  for (let f = 0; f < S.ep.length; f += step) {
    ctx.beginPath(); ctx.moveTo(x(f), plotBottom); ctx.lineTo(x(f), plotBottom + 4); ctx.stroke();
    ctx.fillText(String(f), x(f), plotBottom + 15);
  }
  ctx.textAlign = "right"; ctx.fillText("frame", PAD.left - 12, plotBottom + 15);
  // playhead
  ctx.strokeStyle = "#d00"; ctx.lineWidth = 2; ctx.beginPath();
  ctx.moveTo(x(S.frame), bandTop - 4); ctx.lineTo(x(S.frame), plotBottom); ctx.stroke(); ctx.lineWidth = 1;
}

function intervalAt(f) {
  return S.labels.intervals.find((iv) => iv.first <= f && f <= iv.last);
}

function setupTimeline() {
  const c = $("timeline");
  let dragging = false;
  const seek = (ev) => {
    const { fAt } = timelineGeometry();
    const r = c.getBoundingClientRect();
    return fAt(ev.clientX - r.left);
  };
  c.addEventListener("mousedown", (ev) => {
    if (!S.ep) return;
    dragging = true;
    const f = seek(ev);
    const r = c.getBoundingClientRect();
    if (ev.clientY - r.top < PAD.top + PAD.bands) {
      const iv = intervalAt(f);
      S.selected = iv ? iv.id : null;
      renderLabels();
    }
    showFrame(f);
  });
  window.addEventListener("mousemove", (ev) => { if (dragging) showFrame(seek(ev)); });
  window.addEventListener("mouseup", () => { dragging = false; });
  window.addEventListener("resize", drawTimeline);
}

// ---- labels -------------------------------------------------------------------

function renderLabels() {
  const body = $("intervals").querySelector("tbody");
  body.innerHTML = "";
  for (const iv of S.labels.intervals) {
    const tr = document.createElement("tr");
    tr.dataset.id = iv.id;
    if (S.selected === iv.id) tr.className = "selected";
    const kinds = [`<option value="">unknown</option>`]
      .concat(S.ds.kinds.map((k) => `<option ${k.name === iv.kind ? "selected" : ""}>${k.name}</option>`));
    tr.innerHTML = `<td><select>${kinds.join("")}</select></td><td class="first">${iv.first}</td><td class="last">${iv.last}</td>` +
      `<td>${iv.last - iv.first + 1}</td><td><input type="text" value="${(iv.note || "").replace(/"/g, "&quot;")}" placeholder="note"></td>` +
      `<td>${iv.labeled_by || ""}</td><td><button title="delete (Del)">✕</button></td>`;
    tr.onclick = (ev) => {
      if (ev.target.tagName === "SELECT" || ev.target.tagName === "INPUT") return;
      S.selected = iv.id; renderLabels(); showFrame(iv.first);
    };
    tr.querySelector("select").onchange = (ev) => put({ ...iv, kind: ev.target.value || null });
    tr.querySelector("input").onchange = (ev) => put({ ...iv, note: ev.target.value || null });
    tr.querySelector("button").onclick = (ev) => { ev.stopPropagation(); remove(iv.id); };
    body.appendChild(tr);
  }
  $("reviewed").checked = S.labels.reviewed;
  $("legend").innerHTML = S.ds.kinds.map((k, i) => `<span style="--c:${KIND_COLORS[i]}">${i + 1} ${k.name}</span>`).join("") +
    `<span style="--c:${UNKNOWN_COLOR}">0 unknown</span>`;
  drawTimeline();
}

async function send(edit, inverse) {
  const episode = S.ep.index;
  status("saving…", "saving");
  try {
    const labels = await api(`/api/episode/${episode}/edit`, {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(edit),
    });
    if (inverse) S.undo.push({ episode, edit: inverse });
    if (S.ep.index === episode) { S.labels = labels; renderLabels(); episodeSummary(); }
    status(`saved ${new Date().toLocaleTimeString()}`, "saved");
  } catch (e) {
    status(`not saved: ${e.message}`, "error");
  }
}

function put(interval) {
  const old = S.labels.intervals.find((i) => i.id === interval.id);
  const inverse = old ? { op: "put", interval: old } : { op: "delete", id: interval.id };
  return send({ op: "put", interval }, inverse);
}

function remove(id) {
  const old = S.labels.intervals.find((i) => i.id === id);
  if (!old) return;
  if (S.selected === id) S.selected = null;
  return send({ op: "delete", id }, { op: "put", interval: old });
}

function newId() {
  return `e${S.ep.index}-${Date.now().toString(36)}${Math.floor(Math.random() * 1e6).toString(36)}`;
}

function markEnd() {
  const sel = S.labels.intervals.find((i) => i.id === S.selected);
  if (S.mark === null && sel) { // move the selected interval's end here
    return put({ ...sel, first: Math.min(sel.first, S.frame), last: Math.max(sel.first, S.frame) });
  }
  if (S.mark === null) { status("mark a start with [ first", "error"); return; }
  const first = Math.min(S.mark, S.frame), last = Math.max(S.mark, S.frame);
  const interval = { id: newId(), first, last, kind: currentKindName(), note: null };
  S.mark = null; S.selected = interval.id;
  updateFrameLabel();
  return put(interval);
}

async function undo() {
  const last = S.undo.pop();
  if (!last) { status("nothing to undo", ""); return; }
  if (S.ep.index !== last.episode) await openEpisode(last.episode);
  await send(last.edit, null);
}

function toggleReviewed() {
  const now = !S.labels.reviewed;
  send({ op: "review", reviewed: now }, { op: "review", reviewed: !now });
}

function jumpScore(dir) {
  if (!S.scores) {
    const ivs = S.labels.intervals.map((i) => i.first).filter((f) => (dir > 0 ? f > S.frame : f < S.frame));
    if (ivs.length) showFrame(dir > 0 ? Math.min(...ivs) : Math.max(...ivs));
    return;
  }
  for (let f = S.frame + dir; f >= 0 && f < S.scores.length; f += dir) {
    const up = S.scores[f] >= 0.5 && (f === 0 || S.scores[f - 1] < 0.5);
    if (up) return showFrame(f);
  }
}

function onKey(ev) {
  if (!S.ep || ev.target.tagName === "INPUT" || ev.target.tagName === "SELECT") return;
  const k = ev.key;
  const step = ev.shiftKey ? 10 : 1;
  if (k === " ") { S.playing = !S.playing; updateFrameLabel(); }
  else if (k === "ArrowRight") showFrame(S.frame + step);
  else if (k === "ArrowLeft") showFrame(S.frame - step);
  else if (k === "Home") showFrame(0);
  else if (k === "End") showFrame(S.ep.length - 1);
  else if (k === "[") { S.mark = S.frame; updateFrameLabel(); drawTimeline(); }
  else if (k === "]") markEnd();
  else if (k >= "1" && k <= "5") {
    S.kind = Math.min(Number(k) - 1, S.ds.kinds.length - 1); updateFrameLabel();
    const sel = S.labels.intervals.find((i) => i.id === S.selected);
    if (sel) put({ ...sel, kind: currentKindName() });
  } else if (k === "0") {
    S.kind = null; updateFrameLabel();
    const sel = S.labels.intervals.find((i) => i.id === S.selected);
    if (sel) put({ ...sel, kind: null });
  } else if (k === "Delete" || k === "Backspace") { if (S.selected) remove(S.selected); }
  else if ((k === "z" || k === "Z") && !ev.altKey) undo();
  else if (k === "r" || k === "R") toggleReviewed();
  else if (k === "n" || k === "N") openEpisode(Math.min(S.ds.episodes.length - 1, S.ep.index + 1));
  else if (k === "p" || k === "P") openEpisode(Math.max(0, S.ep.index - 1));
  else if (k === "j" || k === "J") jumpScore(1);
  else if (k === "k" || k === "K") jumpScore(-1);
  else if (k === "Escape") { S.mark = null; S.selected = null; renderLabels(); updateFrameLabel(); }
  else return;
  ev.preventDefault();
}

// Another tab's edits show up here within a few seconds.
async function poll() {
  if (S.ep && document.visibilityState === "visible") {
    try {
      const ep = await api(`/api/episode/${S.ep.index}`);
      if (JSON.stringify(ep.labels) !== JSON.stringify(S.labels)) { S.labels = ep.labels; renderLabels(); episodeSummary(); }
    } catch (_) { /* the server may be restarting */ }
  }
  setTimeout(poll, 3000);
}

async function main() {
  S.ds = await api("/api/dataset");
  $("dataset-name").textContent = `${S.ds.root} → ${S.ds.labels}`;
  $("kinds").innerHTML = S.ds.kinds.map((k, i) =>
    `<li><strong style="color:${KIND_COLORS[i]}">${i + 1} ${k.name}</strong>: ${k.definition}</li>`).join("");
  ["back10", "back1", "fwd1", "fwd10"].forEach((id, i) => {
    $(id).onclick = () => showFrame(S.frame + [-10, -1, 1, 10][i]);
  });
  $("play").onclick = () => { S.playing = !S.playing; updateFrameLabel(); };
  $("reviewed").onchange = toggleReviewed;
  $("filter").oninput = renderEpisodes;
  document.addEventListener("keydown", onKey);
  setupTimeline();
  renderEpisodes();
  const first = S.ds.episodes.find((e) => !e.reviewed) || S.ds.episodes[0];
  if (first) await openEpisode(first.index);
  status("ready", "saved");
  requestAnimationFrame(tick);
  poll();
}

main().catch((e) => status(`failed: ${e.message}`, "error"));
