// The status page: polls /status.json and /view.jpg of the vodomd that
// served it; no library, no network beyond it (the rig has no internet).
"use strict";

const $ = (id) => document.getElementById(id);
const fixed = (x, n) => (typeof x === "number" && isFinite(x) ? x.toFixed(n) : "–");

let lastFrame = -1;
let imageBusy = false;
let control = false;

function refreshImage(frame) {
  if (imageBusy || frame === lastFrame) return;
  imageBusy = true;
  const img = new Image();
  img.onload = () => {
    $("view").src = img.src;
    $("view").dataset.image = "loaded";
    lastFrame = frame;
    imageBusy = false;
  };
  img.onerror = () => { imageBusy = false; };
  img.src = "view.jpg?frame=" + frame;
}

// Ticks at 1, 2 or 5 times a power of ten, about `count` of them over `span`.
function tickStep(span, count) {
  const raw = span / count;
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

function drawTrack(status) {
  const canvas = $("track");
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height, margin = 40;
  const points = status.track || [];
  const stations = status.snapshots || [];
  ctx.clearRect(0, 0, W, H);
  let xs = [0], zs = [0];
  for (const p of points) { xs.push(p[0]); zs.push(p[1]); }
  for (const s of stations) { xs.push(s.x); zs.push(s.z); }
  let x0 = Math.min(...xs), x1 = Math.max(...xs), z0 = Math.min(...zs), z1 = Math.max(...zs);
  const span = Math.max(x1 - x0, z1 - z0, 1.0) * 1.1;
  const cx = (x0 + x1) / 2, cz = (z0 + z1) / 2;
  const scale = (Math.min(W, H) - 2 * margin) / span;
  const X = (x) => W / 2 + (x - cx) * scale;
  const Z = (z) => H / 2 - (z - cz) * scale;  // forward is up
  const style = getComputedStyle(document.body);
  const ink = style.color || "#000";
  // Axes with ticks along the left and bottom edges, and a light grid.
  const step = tickStep(span, 6);
  ctx.font = "12px system-ui, sans-serif";
  ctx.lineWidth = 1;
  ctx.strokeStyle = "rgba(128,128,128,0.3)";
  ctx.fillStyle = ink;
  ctx.textAlign = "center";
  for (let x = Math.ceil((cx - span / 2) / step) * step; x <= cx + span / 2; x += step) {
    ctx.beginPath(); ctx.moveTo(X(x), margin / 2); ctx.lineTo(X(x), H - margin); ctx.stroke();
    ctx.fillText(x.toFixed(step < 1 ? 1 : 0), X(x), H - margin + 16);
  }
  ctx.textAlign = "right";
  for (let z = Math.ceil((cz - span / 2) / step) * step; z <= cz + span / 2; z += step) {
    ctx.beginPath(); ctx.moveTo(margin, Z(z)); ctx.lineTo(W - margin / 2, Z(z)); ctx.stroke();
    ctx.fillText(z.toFixed(step < 1 ? 1 : 0), margin - 4, Z(z) + 4);
  }
  ctx.textAlign = "center";
  ctx.fillText("x (m)", W / 2, H - 6);
  ctx.save(); ctx.translate(12, H / 2); ctx.rotate(-Math.PI / 2); ctx.fillText("z (m)", 0, 0); ctx.restore();
  // The path, the origin, the stations with their labels, the rig now.
  ctx.strokeStyle = "#1565c0";
  ctx.lineWidth = 2;
  ctx.beginPath();
  points.forEach((p, i) => (i ? ctx.lineTo(X(p[0]), Z(p[1])) : ctx.moveTo(X(p[0]), Z(p[1]))));
  ctx.stroke();
  ctx.fillStyle = "#555";
  ctx.fillRect(X(0) - 3, Z(0) - 3, 6, 6);
  ctx.textAlign = "left";
  for (const s of stations) {
    ctx.fillStyle = "#c62828";
    ctx.fillRect(X(s.x) - 5, Z(s.z) - 5, 10, 10);
    ctx.fillStyle = ink;
    ctx.fillText(s.scan || "#" + s.seq, X(s.x) + 8, Z(s.z) - 6);
  }
  if (points.length) {
    const p = points[points.length - 1];
    ctx.fillStyle = "#1565c0";
    ctx.beginPath(); ctx.arc(X(p[0]), Z(p[1]), 6, 0, 2 * Math.PI); ctx.fill();
  }
  canvas.dataset.points = String(points.length);
}

function show(status) {
  const pose = status.pose || {};
  const health = status.health || {};
  document.body.dataset.state = pose.state || "unknown";
  $("state").textContent = pose.state || "unknown";
  $("reason").textContent = pose.reason || "";
  $("frame").textContent = pose.frame >= 0 ? "frame " + pose.frame : "";
  $("quality").textContent = fixed(pose.quality, 2);
  $("fps").textContent = health.pipeline ? fixed(health.pipeline.fps, 1) + " fps" : "–";
  $("features").textContent = pose.features !== undefined ? pose.features + " (" + pose.inliers + " used)" : "–";
  const p = pose.position || [];
  $("position").textContent = p.length ? p.map((v) => fixed(v, 3)).join("  ") + " m" : "–";
  if (pose.covariance) {
    const c = pose.covariance;
    $("sigma").textContent = fixed(1000 * Math.sqrt(c[0][0] + c[1][1] + c[2][2]), 1) + " mm, " +
      fixed((180 / Math.PI) * Math.sqrt(c[3][3] + c[4][4] + c[5][5]), 2) + "°";
  } else {
    $("sigma").textContent = "–";
  }
  $("site").textContent = pose.T_site ? [0, 1, 2].map((r) => fixed(pose.T_site[r][3], 3)).join("  ") + " m" : "not set";
  const clock = health.clock || {};
  $("clock").textContent = clock.synchronised === true ? "synchronised" : clock.synchronised === false ? "not synchronised" : "unknown";
  const journal = health.journal || {};
  $("journal").textContent = journal.problem ? journal.problem : journal.writable ? "stored on disk" : "–";
  $("journal").classList.toggle("problem", !!journal.problem);
  $("cameras").replaceChildren(...(health.cameras || []).map((c) => {
    const li = document.createElement("li");
    li.textContent = c.name + ": " + (c.state || "replay") + ", " + fixed(c.fps, 1) + " fps" +
      (c.last_error ? " (" + c.last_error + ")" : "");
    return li;
  }));
  $("snapshots").replaceChildren(...(status.snapshots || []).slice().reverse().map((s) => {
    const tr = document.createElement("tr");
    for (const v of [s.seq, s.scan, fixed(s.position[0], 3), fixed(s.position[1], 3), fixed(s.position[2], 3)]) {
      const td = document.createElement("td");
      td.textContent = v;
      tr.appendChild(td);
    }
    return tr;
  }));
  control = status.control === true;
  $("snapshot").disabled = !control;
  $("snapshot").title = control ? "" : "snapshots are allowed only from the addresses in vodomd's 'allow'";
  drawTrack(status);
  if (pose.frame >= 0) refreshImage(pose.frame);
}

async function poll() {
  try {
    const reply = await fetch("status.json", { cache: "no-store" });
    if (reply.ok) show(await reply.json());
  } catch (e) {
    document.body.dataset.state = "unknown";
    $("state").textContent = "no connection";
  }
  setTimeout(poll, 400);
}

$("snapshot-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  if (!control) return;
  $("snapshot").disabled = true;
  $("snapshot-result").textContent = "waiting for the rig to stand still…";
  try {
    const reply = await fetch("snapshot", {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ scan: $("label").value }),
    });
    const r = await reply.json();
    $("snapshot-result").textContent = r.ok ? "snapshot " + r.seq + " stored" : "not stored: " + r.error.message;
  } catch (e) {
    $("snapshot-result").textContent = "not stored: no connection";
  }
  $("snapshot").disabled = !control;
});

poll();
