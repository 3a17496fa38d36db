// `sidefx label serve` in a real headless browser (Debian's Chromium driven
// by playwright-core): load an episode, scrub, mark an interval with the
// keyboard, undo, reload and find the interval kept on disk and on the page.
// Usage: node label_ui/test.mjs [SCREENSHOT.png]   (SIDEFX_BIN, CHROMIUM)
import { chromium } from "playwright-core";
import { spawn, execFileSync } from "node:child_process";
import assert from "node:assert/strict";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";

const bin = process.env.SIDEFX_BIN || path.resolve("target/debug/sidefx");
const browserPath = process.env.CHROMIUM || "/usr/bin/chromium";
const shot = process.argv[2];
const tmp = fs.mkdtempSync(path.join(os.tmpdir(), "sidefx-label-ui-"));
const ds = path.join(tmp, "recording");
const labels = path.join(tmp, "labels.json");

execFileSync(bin, ["dataset", "synth", "--out", ds, "--episodes", "3", "--resolution", "64", "--video", "--seed", "2"]);
// A label file with nothing marked yet, as a team starts.
execFileSync(bin, ["label", "export", ds, "--out", labels]);
const fresh = JSON.parse(fs.readFileSync(labels, "utf8"));
for (const e of fresh.episodes) { e.reviewed = false; e.intervals = []; }
fs.writeFileSync(labels, JSON.stringify(fresh));

const server = spawn(bin, ["label", "serve", ds, "--labels", labels, "--port", "0", "--user", "ci"], { stdio: ["ignore", "pipe", "inherit"] });
const url = await new Promise((ok, fail) => {
  let out = "";
  server.stdout.on("data", (d) => {
    out += d;
    const m = out.match(/http:\/\/[0-9.]+:[0-9]+\//);
    if (m) ok(m[0]);
  });
  server.on("exit", (code) => fail(new Error(`sidefx label serve exited with ${code}`)));
});

const browser = await chromium.launch({ executablePath: browserPath, args: ["--no-sandbox"] });
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 860 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(e.message));
  const frameNow = async () => Number(await page.getAttribute("#frame-label", "data-frame"));
  const waitFrame = (f) => page.waitForFunction((f) => document.querySelector("#frame-label").dataset.frame === String(f), f);
  const rows = () => page.locator("#intervals tbody tr").count();
  const saved = (n) => page.waitForFunction((n) =>
    document.querySelector("#save-status").className.includes("saved") &&
    document.querySelectorAll("#intervals tbody tr").length === n, n);

  await page.goto(url);
  await page.waitForSelector("#episodes li");
  assert.equal(await page.locator("#episodes li").count(), 3);
  await waitFrame(0);
  // Both cameras drew frame 0.
  await page.waitForFunction(() => [...document.querySelectorAll("#cameras canvas")].every((c) => c.width > 0));
  assert.match(await page.textContent("#instruction"), /Task: /);

  // Scrub: a click half way along the timeline lands half way through.
  const len = Number((await page.textContent("#frame-label")).match(/\/ (\d+)/)[1]) + 1;
  const box = await page.locator("#timeline").boundingBox();
  await page.mouse.click(box.x + 44 + (box.width - 56) * 0.5, box.y + 100);
  const mid = await frameNow();
  assert.ok(Math.abs(mid - (len - 1) / 2) <= 1, `clicked half way, got frame ${mid} of ${len}`);

  // Keys: first frame, two on, mark, ten and two on, kind 4, mark the end.
  await page.keyboard.press("Home");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await waitFrame(2);
  await page.keyboard.press("[");
  await page.keyboard.press("Shift+ArrowRight");
  await page.keyboard.press("ArrowRight");
  await page.keyboard.press("ArrowRight");
  await waitFrame(14);
  await page.keyboard.press("4");
  await page.keyboard.press("]");
  await saved(1);

  // A second interval, undone.
  await page.keyboard.press("End");
  await page.keyboard.press("[");
  await page.keyboard.press("ArrowLeft");
  await page.keyboard.press("]");
  await saved(2);
  await page.keyboard.press("z");
  await saved(1);

  const onDisk = JSON.parse(fs.readFileSync(labels, "utf8")).episodes[0].intervals;
  assert.equal(onDisk.length, 1, JSON.stringify(onDisk));
  assert.deepEqual([onDisk[0].first, onDisk[0].last, onDisk[0].kind, onDisk[0].labeled_by], [2, 14, "disturbance", "ci"]);

  // Reload: the interval is there, from the file.
  await page.reload();
  await page.waitForSelector("#intervals tbody tr");
  assert.equal(await rows(), 1);
  assert.equal(await page.textContent("#intervals tbody tr .first"), "2");
  assert.equal(await page.textContent("#intervals tbody tr .last"), "14");
  assert.equal(await page.inputValue("#intervals tbody tr select"), "disturbance");

  // Reviewed with the keyboard: the episode list counts it.
  await page.keyboard.press("r");
  await page.waitForFunction(() => document.querySelector("#progress-text").textContent.startsWith("1 of 3"));
  assert.equal(JSON.parse(fs.readFileSync(labels, "utf8")).episodes[0].reviewed, true);
  assert.deepEqual(errors, []);
  if (shot) await page.screenshot({ path: shot });
  console.log(`label page: ok (${url}, ${len} frames, labels in ${labels})`);
} finally {
  await browser.close();
  server.kill();
}
