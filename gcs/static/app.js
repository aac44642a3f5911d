// GoalSwarm ground station page: WebSocket feed -> tile layers + state -> canvas and tables.
// Binary frames carry changed PNG tiles of the north-up map picture (see gcs/tiles.py);
// text frames are JSON ("hello" once, then "state" at the server's update rate).
"use strict";

const gcs = {            // page state, also read by the browser test
  hello: null, state: null, frames: 0, tileFrames: 0, tiles: 0, bytes: 0,
  t0: performance.now(), trails: {}, events: [], connected: false, tilesByLayer: {},
};
window.gcs = gcs;

const $ = (id) => document.getElementById(id);
const view = $("map"), ctx = view.getContext("2d");
const layers = {};        // name -> offscreen canvas of the picture (width_px square)
let layerNames = {};      // id -> name

function makeLayer(w, fill) {
  const c = document.createElement("canvas");
  c.width = w; c.height = w;
  const g = c.getContext("2d");
  g.fillStyle = `rgb(${fill.join(",")})`; g.fillRect(0, 0, w, w);
  return c;
}

function onHello(h) {
  gcs.hello = h;
  layerNames = {};
  for (const [name, id] of Object.entries(h.layers)) {
    layerNames[id] = name;
    layers[name] = makeLayer(h.width_px, h.fill_rgb);
  }
  gcs.trails = {};
  for (const d of h.state.drones) gcs.trails[d.id] = (d.trail_px || []).slice();
  gcs.events = h.events || [];
  renderEvents();
  onState(h.state);
}

async function onTiles(buf) {
  const dv = new DataView(buf);
  if (dv.getUint8(0) !== 71 || dv.getUint8(1) !== 84) return;  // "GT"
  const layer = layerNames[dv.getUint8(3)], tile = dv.getUint16(4, true), n = dv.getUint16(8, true);
  const target = layers[layer];
  if (!target) return;
  const g = target.getContext("2d");
  let off = 10;
  const jobs = [];
  for (let i = 0; i < n; i++) {
    const tr = dv.getUint8(off), tc = dv.getUint8(off + 1), len = dv.getUint32(off + 2, true);
    off += 6;
    const blob = new Blob([new Uint8Array(buf, off, len)], { type: "image/png" });
    off += len;
    jobs.push(createImageBitmap(blob).then((bmp) => { g.drawImage(bmp, tc * tile, tr * tile); bmp.close(); }));
  }
  await Promise.all(jobs);
  gcs.tileFrames += 1; gcs.tiles += n;
  gcs.tilesByLayer[layer] = (gcs.tilesByLayer[layer] || 0) + n;
  draw();
}

function onState(s) {
  gcs.state = s;
  if (s.events) { gcs.events = s.events; renderEvents(); }
  const step = gcs.hello ? 0.1 / gcs.hello.cell_m : 2;   // 10 cm in picture pixels
  for (const d of s.drones) {
    if (!d.pose) continue;
    const t = gcs.trails[d.id] || (gcs.trails[d.id] = []);
    const last = t[t.length - 1], p = d.pose.px;
    if (!last || Math.hypot(last[0] - p[0], last[1] - p[1]) >= step) t.push(p);
    if (t.length > 2000) t.shift();
  }
  renderMission(s);
  renderDrones(s);
  draw();
}

function colour(i, a = 1) {
  const c = gcs.hello ? gcs.hello.drone_rgb[(i - 1) % gcs.hello.drone_rgb.length] : [255, 255, 255];
  return `rgba(${c[0]},${c[1]},${c[2]},${a})`;
}

// The part of the picture shown: the explored area and the drones (+ 1.5 m), or all of it.
function viewWindow() {
  const w = gcs.hello.width_px, s = gcs.state;
  if (!$("zoom").checked || !s || !s.bbox_px) return [0, 0, w];
  let [x0, y0, x1, y1] = s.bbox_px;
  for (const d of s.drones) {
    if (!d.pose) continue;
    const [x, y] = d.pose.px;
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  }
  const m = 1.5 / gcs.hello.cell_m;
  const side = Math.min(w, Math.max(x1 - x0 + 2 * m, y1 - y0 + 2 * m, 8 / gcs.hello.cell_m));
  const clamp = (v) => Math.max(0, Math.min(w - side, v));
  return [clamp((x0 + x1 - side) / 2), clamp((y0 + y1 - side) / 2), side];
}

function draw() {
  if (!gcs.hello) return;
  const [sx, sy, side] = viewWindow(), k = view.width / side;
  gcs.view = [sx, sy, side];
  const heat = $("heat").checked && layers.heat;
  ctx.imageSmoothingEnabled = false;
  ctx.fillStyle = `rgb(${gcs.hello.fill_rgb.join(",")})`;
  ctx.fillRect(0, 0, view.width, view.height);
  ctx.drawImage(heat ? layers.heat : layers.map, sx, sy, side, side, 0, 0, view.width, view.height);
  const s = gcs.state;
  if (!s) return;
  ctx.save();
  ctx.translate(-sx * k, -sy * k);
  ctx.lineCap = "round"; ctx.lineJoin = "round";
  if ($("trails").checked) {
    for (const [id, t] of Object.entries(gcs.trails)) {
      if (t.length < 2) continue;
      ctx.strokeStyle = colour(+id, 0.75); ctx.lineWidth = 2.5;
      ctx.beginPath(); ctx.moveTo(t[0][0] * k, t[0][1] * k);
      for (const p of t) ctx.lineTo(p[0] * k, p[1] * k);
      ctx.stroke();
    }
  }
  for (const d of s.drones) {
    if ($("claims").checked && d.claim) {
      const [cx, cy] = d.claim.px;
      ctx.setLineDash([6, 5]); ctx.strokeStyle = colour(d.id, 0.95); ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc(cx * k, cy * k, 14, 0, 2 * Math.PI); ctx.stroke();
      if (d.pose) { ctx.beginPath(); ctx.moveTo(d.pose.px[0] * k, d.pose.px[1] * k); ctx.lineTo(cx * k, cy * k); ctx.stroke(); }
      ctx.setLineDash([]);
    }
  }
  for (const e of gcs.events) {
    if (e.kind !== "goal_found" || !e.px) continue;
    ctx.fillStyle = "#ff2d3a"; ctx.strokeStyle = "white"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(e.px[0] * k, e.px[1] * k, 9, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  }
  for (const d of s.drones) {
    if (!d.pose) continue;
    const [x, y] = d.pose.px, yaw = d.pose.yaw_rad, X = x * k, Y = y * k;
    ctx.save(); ctx.translate(X, Y); ctx.rotate(-yaw);
    ctx.fillStyle = colour(d.id); ctx.strokeStyle = d.link_ok ? "white" : "#ff4040"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(18, 0); ctx.lineTo(-10, 10); ctx.lineTo(-5, 0); ctx.lineTo(-10, -10); ctx.closePath();
    ctx.fill(); ctx.stroke(); ctx.restore();
    ctx.font = "bold 13px system-ui"; ctx.fillStyle = "white"; ctx.strokeStyle = "black"; ctx.lineWidth = 3;
    ctx.strokeText(String(d.id), X + 12, Y - 12); ctx.fillText(String(d.id), X + 12, Y - 12);
  }
  ctx.restore();
}

// every string a drone or the bus sent (modes, phases, labels, prompts) is text, never markup
function esc(v) {
  return String(v ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}
function fmt(v, digits = 1, unit = "") { return v === null || v === undefined ? "–" : `${(+v).toFixed(digits)}${unit}`; }

function renderMission(s) {
  const m = s.mission, el = $("mission");
  el.textContent = m.state.replace("_", " ");
  el.className = `pill ${m.state}`;
  $("prompt-now").textContent = m.prompt ? `target: “${m.prompt}”` : "no target";
  $("explored").textContent = `explored ${fmt(s.explored_m2, 1)} m²`;
}

function renderDrones(s) {
  const rows = s.drones.map((d) => {
    const link = d.link_age_s === null ? "<span class=bad>never</span>"
      : `<span class=${d.link_ok ? "ok" : "bad"}>${fmt(d.link_age_s, 1, " s")}</span>`;
    const armed = d.armed === null ? "–" : d.armed ? "<span class=bad>armed</span>" : "disarmed";
    const mode = esc(d.mode ? `${d.mode} / ${d.agent_mode || "–"}` : (d.agent_mode || "–"));
    const claim = d.claim ? `#${d.claim.frontier_id} (${fmt(d.claim.x_m)}, ${fmt(d.claim.y_m)})` : "–";
    const batt = d.battery === null ? "–" : `${Math.round(d.battery * 100)} %`;
    return `<tr data-id="${d.id}"><td><span class=dot style="background:${colour(d.id)}"></span>${d.id}</td>` +
      `<td>${mode}</td><td>${armed}</td><td>${esc(d.phase || "–")}</td><td>${d.pose ? fmt(d.pose.z_m, 2, " m") : "–"}</td>` +
      `<td>${batt}</td><td>${link}</td><td>${claim}</td></tr>`;
  });
  $("drones").tBodies[0].innerHTML = rows.join("");
}

function renderEvents() {
  const items = gcs.events.slice().reverse().map((e) => {
    const t = `<span class=t>${fmt(e.t_s, 1, " s")}</span>`;
    if (e.kind === "goal_found") {
      const where = e.from_memory ? " <b>from memory</b> (a frame seen earlier)" : "";
      return `<li>${t}<b>goal found</b> “${esc(e.label)}” by drone ${esc(e.drone)}${where} at (${fmt(e.x_m, 2)}, ${fmt(e.y_m, 2)}) m, conf ${fmt(e.confidence, 2)}</li>`;
    }
    if (e.kind === "command") return `<li>${t}command <b>${esc(e.command)}</b>${e.prompt ? ` “${esc(e.prompt)}”` : ""}</li>`;
    return `<li>${t}${esc(e.kind)}</li>`;
  });
  $("events").innerHTML = items.join("") || "<li class=muted>no events yet</li>";
}

// ---------------------------------------------------------------- mission control
async function post(path, body) {
  const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  const j = await r.json();
  if (!r.ok) throw new Error(j.detail || r.statusText);
  return j;
}

async function command(cmd, prompt = "") {
  const toast = $("toast");
  try {
    const req = await post("/api/command", { command: cmd, prompt });
    $("confirm-text").textContent = req.summary;
    const dlg = $("confirm");
    dlg.returnValue = "";
    dlg.showModal();
    const answer = await new Promise((res) => dlg.addEventListener("close", () => res(dlg.returnValue), { once: true }));
    if (answer !== "ok") { toast.textContent = `${cmd}: cancelled`; return; }
    const done = await post("/api/command/confirm", { token: req.token });
    toast.textContent = "sent: " + done.sent.map((c) => c.command + (c.prompt ? ` “${c.prompt}”` : "")).join(", ");
  } catch (err) {
    toast.textContent = `${cmd}: ${err.message}`;
  }
}

$("prompt-form").addEventListener("submit", (e) => { e.preventDefault(); command("set_prompt", $("prompt").value.trim()); });
$("start").addEventListener("click", () => command("start", $("prompt").value.trim()));
$("abort").addEventListener("click", () => command("abort"));
for (const id of ["trails", "claims", "zoom"]) $(id).addEventListener("change", draw);
$("heat").addEventListener("change", () => { if (gcs.ws && gcs.connected) gcs.ws.send(JSON.stringify({ heat: $("heat").checked })); draw(); });

$("snapshot").addEventListener("click", () => {
  view.toBlob((blob) => {
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = `goalswarm-map-${new Date().toISOString().replace(/[:.]/g, "-")}.png`;
    document.body.appendChild(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 5000);
  }, "image/png");
});

// ---------------------------------------------------------------- feed
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  gcs.ws = ws;
  ws.onopen = () => {
    gcs.connected = true; $("conn").textContent = "live"; $("conn").className = "pill on";
    if ($("heat").checked) ws.send(JSON.stringify({ heat: true }));
  };
  ws.onclose = () => {
    gcs.connected = false; $("conn").textContent = "offline"; $("conn").className = "pill off";
    setTimeout(connect, 1000);
  };
  ws.onmessage = (ev) => {
    gcs.frames += 1;
    if (typeof ev.data === "string") {
      gcs.bytes += ev.data.length;
      const msg = JSON.parse(ev.data);
      if (msg.type === "hello") onHello(msg); else if (msg.type === "state" && gcs.hello) onState(msg);
    } else {
      gcs.bytes += ev.data.byteLength;
      onTiles(ev.data);
    }
  };
}

setInterval(() => {
  const dt = (performance.now() - gcs.t0) / 1000;
  $("rate").textContent = `${(gcs.bytes / 1024 / dt).toFixed(1)} KB/s · ${gcs.tileFrames} tile frames`;
}, 1000);

connect();
