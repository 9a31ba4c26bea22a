// The grasp page: sends the two images to POST /grasp once, then draws the grasps on the colour
// image and fills the table, the timings and the heat maps from that one answer (one inference a
// view). No framework, no build step.
"use strict";

const $ = (id) => document.getElementById(id);
const FADED = [40, 44, 56];  // background of a faded map pixel
const EXAMPLE = { rgb: "/static/examples/scene-rgb.png", depth: "/static/examples/scene-depth.png" };

// ------------------------------------------------------------------ colour maps
// Viridis at 9 stops, linearly interpolated (enough for a heat map).
const VIRIDIS = [
  [68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
  [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37],
];

function viridis(t) {
  const x = Math.min(1, Math.max(0, t)) * (VIRIDIS.length - 1);
  const i = Math.min(VIRIDIS.length - 2, Math.floor(x));
  const f = x - i;
  return VIRIDIS[i].map((a, k) => a + (VIRIDIS[i + 1][k] - a) * f);
}

// The angle wraps at +-pi/2, so it gets a cyclic (hue) map.
function hue(t) {
  const h = ((t % 1) + 1) % 1 * 6;
  const c = [Math.abs(h - 3) - 1, 2 - Math.abs(h - 2), 2 - Math.abs(h - 4)];
  return c.map((v) => 40 + 190 * Math.min(1, Math.max(0, v)));
}

// ------------------------------------------------------------------ maps: base64 of little-endian float16
function float16ToNumber(bits) {
  const sign = bits & 0x8000 ? -1 : 1;
  const exponent = (bits >> 10) & 0x1f;
  const fraction = bits & 0x3ff;
  if (exponent === 0) return sign * fraction * 2 ** -24;
  if (exponent === 31) return fraction ? NaN : sign * Infinity;
  return sign * (1 + fraction / 1024) * 2 ** (exponent - 15);
}

function decodeMap(base64) {
  const bytes = Uint8Array.from(atob(base64), (c) => c.charCodeAt(0));
  const view = new DataView(bytes.buffer);
  const values = new Float32Array(bytes.length / 2);
  for (let i = 0; i < values.length; i++) values[i] = float16ToNumber(view.getUint16(2 * i, true));
  return values;
}

// ``weight`` (optional, 0..1 per pixel) fades the colour towards the background: the angle map is
// shown only where Q says there is something to grasp.
function drawMap(canvas, values, shape, colour, low, high, weight) {
  const [rows, cols] = shape;
  canvas.width = cols;
  canvas.height = rows;
  const context = canvas.getContext("2d");
  const image = context.createImageData(cols, rows);
  const span = high - low || 1;
  for (let i = 0; i < values.length; i++) {
    const w = weight ? weight[i] : 1;
    const [r, g, b] = colour((values[i] - low) / span).map((c, k) => FADED[k] + (c - FADED[k]) * w);
    image.data.set([r, g, b, 255], 4 * i);
  }
  context.putImageData(image, 0, 0);
}

function extent(values) {
  let low = Infinity, high = -Infinity;
  for (const v of values) if (Number.isFinite(v)) { low = Math.min(low, v); high = Math.max(high, v); }
  return [low, high];
}

function showMaps(maps) {
  if (!maps) { $("maps-note").textContent = "(not returned)"; return; }
  $("maps-note").textContent = `ROI [${maps.roi.join(", ")}] at ${maps.shape[1]} x ${maps.shape[0]}`;
  const q = decodeMap(maps.q), angle = decodeMap(maps.angle), width = decodeMap(maps.width);
  drawMap($("map-q"), q, maps.shape, viridis, 0, 1);
  $("range-q").textContent = "0 to 1";
  const confidence = q.map((v) => Math.min(1, Math.max(0, v / 0.4)));
  drawMap($("map-angle"), angle, maps.shape, hue, -Math.PI / 2, Math.PI / 2, confidence);
  $("range-angle").textContent = "-pi/2 to pi/2";
  const [low, high] = extent(width);
  drawMap($("map-width"), width, maps.shape, viridis, low, high);
  $("range-width").textContent = `${low.toFixed(0)} to ${high.toFixed(0)}`;
}

// ------------------------------------------------------------------ the overlay
// The colours of service/overlay.py (the PNG overlay of POST /grasp/overlay).
const JAW = "rgb(220, 40, 40)", OPENING = "rgb(40, 200, 60)", BEST = "rgb(255, 215, 0)";

async function drawOverlay(canvas, rgbFile, grasps) {
  const image = await createImageBitmap(rgbFile);
  canvas.width = image.width;
  canvas.height = image.height;
  const context = canvas.getContext("2d");
  context.drawImage(image, 0, 0);
  const thickness = Math.max(1, Math.round(Math.max(image.width, image.height) / 400));
  const edge = (a, b, colour, width) => {
    context.strokeStyle = colour;
    context.lineWidth = width;
    context.beginPath();
    context.moveTo(a[0], a[1]);
    context.lineTo(b[0], b[1]);
    context.stroke();
  };
  // Best last, so on top. Corner 0 -> 1 is the opening axis, so edges 1-2 and 3-0 are the jaws.
  [...grasps].reverse().forEach((g, reversedIndex) => {
    const rank = grasps.length - 1 - reversedIndex;
    const [c0, c1, c2, c3] = g.corners;
    edge(c0, c1, OPENING, thickness);
    edge(c2, c3, OPENING, thickness);
    edge(c1, c2, JAW, thickness + 1);
    edge(c3, c0, JAW, thickness + 1);
    context.fillStyle = rank === 0 ? BEST : JAW;
    context.beginPath();
    context.arc(g.x, g.y, thickness + 1, 0, 2 * Math.PI);
    context.fill();
    context.fillStyle = "white";
    context.font = `${10 * thickness}px sans-serif`;
    context.fillText(`${rank + 1}:${g.quality.toFixed(2)}`, g.x + 4, g.y - 4);
  });
}

// ------------------------------------------------------------------ numbers
function cell(row, text) {
  const td = document.createElement("td");
  td.textContent = text;
  row.appendChild(td);
}

// "pass", the failed checks' names, or "off" (checks=false); checks not run (null) are not listed.
function checkSummary(g) {
  if (!g.checks) return "off";
  const failed = Object.entries(g.checks).filter(([, ok]) => ok === false).map(([name]) => name);
  return failed.length ? failed.join(", ").replaceAll("_", " ") : "pass";
}

function showGrasps(grasps) {
  const body = $("grasps").querySelector("tbody");
  body.replaceChildren();
  if (grasps.length === 0) {
    const row = body.insertRow();
    row.className = "empty";
    cell(row, "no grasp above the quality threshold");
    row.firstChild.colSpan = 8;
    return;
  }
  grasps.forEach((g, i) => {
    const row = body.insertRow();
    row.className = "grasp";
    [i + 1, g.x.toFixed(1), g.y.toFixed(1), (g.angle * 180 / Math.PI).toFixed(1), g.length.toFixed(1),
      g.width.toFixed(1), g.quality.toFixed(3), checkSummary(g)].forEach((v) => cell(row, v));
  });
}

function showTimings(server, roundTrips) {
  const body = $("timings").querySelector("tbody");
  body.replaceChildren();
  const rows = [...Object.entries(server).map(([k, v]) => [`server ${k}`, v]), ...Object.entries(roundTrips)];
  for (const [name, ms] of rows) {
    const row = body.insertRow();
    cell(row, name);
    cell(row, ms.toFixed(1));
  }
}

// ------------------------------------------------------------------ requests
function parameters() {
  const params = new URLSearchParams({
    top_k: $("top-k").value || "5", size: $("size").value || "224", depth_scale: $("depth-scale").value || "0.001",
  });
  const roi = $("roi").value.trim();
  if (roi) params.set("roi", roi);
  return params;
}

async function failure(response) {
  try {
    const body = await response.json();
    return `${response.status} ${body.error}: ${body.detail}`;
  } catch (_) {
    return `${response.status} ${response.statusText}`;
  }
}


async function detect(rgb, depth) {
  const status = $("status");
  status.className = "busy";
  status.textContent = "Detecting...";
  $("result").hidden = true; // an earlier answer must not stand for this request if it fails
  const form = new FormData();
  form.append("rgb", rgb, rgb.name || "rgb.png");
  form.append("depth", depth, depth.name || "depth.png");
  const query = parameters().toString();
  try {
    const start = performance.now();
    const response = await fetch(`/grasp?${query}`, { method: "POST", body: form });
    if (!response.ok) throw new Error(await failure(response));
    const answer = await response.json();
    const roundTrip = performance.now() - start;
    await drawOverlay($("overlay"), rgb, answer.grasps);
    showGrasps(answer.grasps);
    showTimings(answer.timing_ms, { "round trip /grasp": roundTrip });
    showMaps(answer.maps);
    $("result").hidden = false;
    status.className = "done";
    const views = answer.rotations > 1 ? `, the ROI turned ${answer.rotations} ways` : "";
    status.textContent = `${answer.grasps.length} grasp(s) from ${answer.model.name}${views}.`;
  } catch (error) {
    status.className = "error";
    status.textContent = `Failed: ${error.message}`;
  }
}

async function fetchBlob(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: ${response.status}`);
  const blob = await response.blob();
  return new File([blob], url.split("/").pop(), { type: blob.type });
}

$("grasp-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const rgb = $("rgb-file").files[0], depth = $("depth-file").files[0];
  if (!rgb || !depth) {
    $("status").className = "error";
    $("status").textContent = "Choose both a colour and a depth image.";
    return;
  }
  detect(rgb, depth);
});

$("example").addEventListener("click", async () => {
  try {
    const [rgb, depth] = await Promise.all([fetchBlob(EXAMPLE.rgb), fetchBlob(EXAMPLE.depth)]);
    $("depth-scale").value = "0.001";
    $("roi").value = "";
    await detect(rgb, depth);
  } catch (error) {
    $("status").className = "error";
    $("status").textContent = `Cannot load the example: ${error.message}`;
  }
});

fetch("/ready").then((r) => r.json()).then((ready) => {
  $("model-name").textContent = ready.ready ? `Model: ${ready.model}` : "The model is still loading.";
}).catch(() => {});
