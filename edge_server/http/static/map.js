// RoboCloud live map: polls /map, draws the occupancy grid and the labelled objects.
// Labels can come from a public cloud service (free text): only ever inserted as text, never HTML.
"use strict";

const POLL_MS = 1000;
const canvas = document.getElementById("map");
const ctx = canvas.getContext("2d");
const frameSelect = document.getElementById("frame");
const statusEl = document.getElementById("status");
const tbody = document.querySelector("#objects tbody");
const legend = document.getElementById("legend");
const detail = document.getElementById("detail");
const viewsBody = document.querySelector("#views tbody");
const images = new Map(); // png_base64 -> HTMLImageElement
let lastDoc = null;
let discs = []; // [{id, x, y, r}] canvas positions of the drawn objects, for clicks
let selected = null; // the object id shown in the detail panel

// The route the gate took, by the answer's source (result_t.SOURCE_*).
const ROUTES = {
  mission: "edge: mission cloud",
  public: "public cloud",
  unknown: "no answer (unknown)",
  learned: "edge: learned class",
};

// A public or unknown answer stored with confidence 0 had no score (CloudSight gives none; the
// daemon writes None as 0 on the wire and in the store): show no score rather than "0.00".
function scoreText(source, confidence) {
  if (typeof confidence !== "number" || !isFinite(confidence)) return "";
  if ((source === "public" || source === "unknown") && confidence === 0) return "";
  return confidence.toFixed(2);
}

function gridImage(grid) {
  let img = images.get(grid.png_base64);
  if (!img) {
    img = new Image();
    img.onload = () => draw();
    img.src = "data:image/png;base64," + grid.png_base64;
    images.clear();
    images.set(grid.png_base64, img);
  }
  return img;
}

function currentFrame(doc) {
  const names = doc.frames.map((f) => f.name);
  const have = Array.from(frameSelect.options).map((o) => o.value);
  if (names.join("\n") !== have.join("\n")) {
    const keep = frameSelect.value;
    frameSelect.replaceChildren(...names.map((n) => {
      const o = document.createElement("option");
      o.value = n;
      o.textContent = n;
      return o;
    }));
    if (names.includes(keep)) frameSelect.value = keep;
  }
  return doc.frames.find((f) => f.name === frameSelect.value) || doc.frames[0] || null;
}

function bounds(frame) {
  const xs = [], ys = [];
  if (frame.grid) {
    const g = frame.grid;
    xs.push(g.origin[0], g.origin[0] + g.width * g.resolution_m);
    ys.push(g.origin[1], g.origin[1] + g.height * g.resolution_m);
  }
  for (const o of frame.objects) { xs.push(o.xyz[0] - 0.5, o.xyz[0] + 0.5); ys.push(o.xyz[1] - 0.5, o.xyz[1] + 0.5); }
  for (const r of frame.robots || []) { xs.push(r.x - 0.5, r.x + 0.5); ys.push(r.y - 0.5, r.y + 0.5); }
  if (!xs.length) return { x0: -2, x1: 2, y0: -2, y1: 2 };
  return { x0: Math.min(...xs), x1: Math.max(...xs), y0: Math.min(...ys), y1: Math.max(...ys) };
}

function draw() {
  ctx.fillStyle = "#808080";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!lastDoc) return;
  const frame = currentFrame(lastDoc);
  if (!frame) return;
  const b = bounds(frame);
  const s = Math.min(canvas.width / (b.x1 - b.x0), canvas.height / (b.y1 - b.y0));
  const px = (x) => (x - b.x0) * s;
  const py = (y) => (b.y1 - y) * s;
  if (frame.grid) {
    const g = frame.grid;
    const img = gridImage(g);
    if (img.complete && img.naturalWidth) {
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(img, px(g.origin[0]), py(g.origin[1] + g.height * g.resolution_m),
                    g.width * g.resolution_m * s, g.height * g.resolution_m * s);
    }
  }
  // 1 m scale bar, bottom left
  ctx.fillStyle = "#000";
  ctx.fillRect(10, canvas.height - 14, s, 3);
  ctx.font = "12px sans-serif";
  ctx.fillText("1 m", 10, canvas.height - 18);
  // robots: black triangles along their heading
  for (const rb of frame.robots || []) {
    ctx.beginPath();
    [0, 2.5, -2.5].forEach((a, k) => {
      const x = px(rb.x + 0.2 * Math.cos(rb.theta + a)), y = py(rb.y + 0.2 * Math.sin(rb.theta + a));
      if (k === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
    });
    ctx.closePath();
    ctx.fillStyle = "#000";
    ctx.fill();
    ctx.fillText(rb.robot_id, px(rb.x) + 8, py(rb.y) + 16);
  }
  const r = Math.max(7, 0.12 * s);
  ctx.font = "13px sans-serif";
  discs = [];
  for (const o of frame.objects) {
    const x = px(o.xyz[0]), y = py(o.xyz[1]);
    discs.push({ id: o.id, x, y, r });
    ctx.beginPath();
    ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.fillStyle = lastDoc.colours[o.source] || lastDoc.colours.unknown;
    ctx.fill();
    ctx.lineWidth = o.id === selected ? 3 : 1;
    ctx.strokeStyle = "#000";
    ctx.stroke();
    ctx.fillStyle = "#000";
    ctx.fillText(o.label, x + r + 3, y + 4);
  }
}

function cell(text, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  return td;
}

function fillTable(doc) {
  const frame = currentFrame(doc);
  const rows = (frame ? frame.objects : []).map((o) => {
    const tr = document.createElement("tr");
    tr.className = "object src-" + o.source + (o.id === selected ? " selected" : "");
    tr.dataset.id = String(o.id);
    tr.addEventListener("click", () => select(o.id));
    tr.append(cell(String(o.id)), cell(o.label, "label"), cell(o.source, "source"),
              cell(scoreText(o.source, o.confidence), "num score"), cell(String(o.n_observations), "num"),
              cell(o.xyz[0].toFixed(2), "num"), cell(o.xyz[1].toFixed(2), "num"));
    return tr;
  });
  tbody.replaceChildren(...rows);
  legend.replaceChildren(...Object.entries(doc.colours).map(([name, colour]) => {
    const li = document.createElement("li");
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = colour;
    li.append(sw, document.createTextNode(name));
    return li;
  }));
}

// The detail panel: GET /map/objects/{id} (read-only, no token), one row per stored view.
async function select(id) {
  selected = id;
  if (lastDoc) { fillTable(lastDoc); draw(); }
  try {
    const resp = await fetch("/map/objects/" + encodeURIComponent(String(id)), { cache: "no-cache" });
    if (!resp.ok) throw new Error("HTTP " + resp.status);
    showDetail(await resp.json());
  } catch (err) {
    detail.hidden = false;
    document.getElementById("detail-title").textContent = "object " + id;
    document.getElementById("detail-summary").textContent = "cannot load: " + err.message;
    viewsBody.replaceChildren();
  }
}

function showDetail(o) {
  if (o.id !== selected) return; // a later click won
  detail.hidden = false;
  detail.dataset.id = String(o.id);
  document.getElementById("detail-title").textContent = `object ${o.id}: ${o.label}`;
  const score = scoreText(o.source, o.confidence);
  document.getElementById("detail-summary").textContent =
    `${o.source} · ${ROUTES[o.source] || o.source}` + (score ? ` · score ${score}` : " · no score") +
    ` · ${o.n_observations} views` + (o.removed ? " · removed" : "");
  showCrop(o);
  const rows = (o.observations || []).map((v) => {
    const tr = document.createElement("tr");
    tr.className = "view src-" + v.source;
    tr.append(cell(v.request_id), cell(String(v.view_index), "num"), cell(v.robot_id),
              cell(v.label, "label"), cell(ROUTES[v.source] || v.source, "route"),
              cell(scoreText(v.source, v.confidence), "num score"));
    return tr;
  });
  viewsBody.replaceChildren(...rows);
}

// The latest crop (GET /map/objects/{id}/crop): a picture of the robot's surroundings, so only
// with the bearer token (typed into the form, or passed once as #object=ID&token=T: a fragment
// never reaches the server; it is moved to sessionStorage and removed from the address bar).
const TOKEN_KEY = "robocloud_token";
const cropNote = document.getElementById("detail-crop");
const cropImg = document.getElementById("detail-crop-img");
const tokenForm = document.getElementById("token-form");
let cropShown = ""; // "id:request:stamp" of the crop on screen

async function showCrop(o) {
  if (!o.crop) {
    cropNote.textContent = "crop: none kept (the edge keeps the latest crop of each object in memory only)";
    cropImg.hidden = true; tokenForm.hidden = true; cropShown = "";
    return;
  }
  const c = o.crop;
  const what = `crop: request ${c.request_id}, view ${c.view_index}` +
    (c.faces_blurred ? `, ${c.faces_blurred} face(s) blurred` : "");
  const key = `${o.id}:${c.request_id}:${c.stamp}`;
  if (key === cropShown) return;
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (!token) {
    cropNote.textContent = what + " · the crop needs the bearer token";
    cropImg.hidden = true; tokenForm.hidden = false;
    return;
  }
  try {
    const resp = await fetch(`/map/objects/${encodeURIComponent(String(o.id))}/crop`,
                             { headers: { Authorization: "Bearer " + token }, cache: "no-store" });
    if (resp.status === 401 || resp.status === 403) {
      sessionStorage.removeItem(TOKEN_KEY);
      cropNote.textContent = what + ` · token refused (HTTP ${resp.status})`;
      cropImg.hidden = true; tokenForm.hidden = resp.status === 403;
      return;
    }
    if (!resp.ok) throw new Error("HTTP " + resp.status);
    const blob = new Blob([await resp.arrayBuffer()], { type: "image/jpeg" });
    const url = await new Promise((ok, fail) => {
      const r = new FileReader();
      r.onload = () => ok(r.result); r.onerror = () => fail(r.error);
      r.readAsDataURL(blob); // a data: URL: the page's CSP allows img-src 'self' data: only
    });
    if (o.id !== selected) return;
    cropImg.src = url; cropImg.hidden = false; tokenForm.hidden = true;
    cropNote.textContent = what; cropShown = key;
  } catch (err) {
    cropNote.textContent = what + " · cannot load: " + err.message;
    cropImg.hidden = true;
  }
}

tokenForm.addEventListener("submit", (ev) => {
  ev.preventDefault();
  const t = document.getElementById("token").value.trim();
  if (t) sessionStorage.setItem(TOKEN_KEY, t);
  document.getElementById("token").value = "";
  cropShown = "";
  if (selected !== null) select(selected);
});

canvas.addEventListener("click", (ev) => {
  const rect = canvas.getBoundingClientRect();
  const x = (ev.clientX - rect.left) * (canvas.width / rect.width);
  const y = (ev.clientY - rect.top) * (canvas.height / rect.height);
  const hit = discs.find((d) => Math.hypot(d.x - x, d.y - y) <= d.r + 2);
  if (hit) select(hit.id);
});

async function poll() {
  try {
    const resp = await fetch("/map", { cache: "no-cache" });
    if (!resp.ok) throw new Error("HTTP " + resp.status);
    const doc = await resp.json();
    if (!lastDoc || doc.revision !== lastDoc.revision || !tbody.children.length) {
      const first = !lastDoc;
      lastDoc = doc;
      fillTable(doc);
      draw();
      if (first) fromHash();
      else if (selected !== null) select(selected); // new views of the shown object
    }
    const frame = currentFrame(doc);
    const n = frame ? frame.objects.length : 0;
    statusEl.className = "";
    statusEl.textContent = `revision ${doc.revision} · ${n} objects · ${new Date().toLocaleTimeString()}`;
    document.body.dataset.revision = String(doc.revision);
  } catch (err) {
    statusEl.className = "error";
    statusEl.textContent = "cannot load /map: " + err.message;
  } finally {
    setTimeout(poll, POLL_MS);
  }
}

// A link to an object: /#object=ID opens its detail panel.
function fromHash() {
  const m = /^#object=(\d+)(?:&token=([^&]+))?$/.exec(location.hash);
  if (!m) return;
  if (m[2]) {
    sessionStorage.setItem(TOKEN_KEY, decodeURIComponent(m[2]));
    history.replaceState(null, "", "#object=" + m[1]);
  }
  select(Number(m[1]));
}
window.addEventListener("hashchange", fromHash);

frameSelect.addEventListener("change", () => { if (lastDoc) { fillTable(lastDoc); draw(); } });
poll();
