// Canvas drawing of the live view: the top-down map and the side view. World frame ENU, metres. Vehicles, trails and
// labels are drawn one path (or one style) per colour, so that 64 vehicles cost a few strokes, not 64 each.
export const COLORS = { quad_a: "#58a6ff", quad_b: "#ffa657", other: "#d2a8ff", leader: "#f2cc60",
  segment: "#7ee787", lost: "#f85149", obstacle: "#3a4654", obstacleEdge: "#8b98a5", grid: "#1c242d",
  text: "#e6edf3", muted: "#a8b6c4", target: "#7ee787", selected: "#ffffff", trail: 0.55, fence: "#f85149" };
const MANY = 16;  // vehicles above which a map label is the sysid alone (the colour tells the type)

export const typeColor = (t) => COLORS[t] || COLORS.other;

// keep the canvas's pixels matched to its size on screen (and the device pixel ratio)
export function fit(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const h = Math.max(1, Math.round(canvas.clientWidth * dpr * canvas.dataset.aspect));
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
    return true;
  }
  return false;
}

function bounds(scene, points) {
  if (scene) return { min: scene.map.min, max: scene.map.max };
  if (!points.length) return { min: [-20, -20, 0], max: [20, 20, 20] };
  const xs = points.map((p) => p[0]);
  const ys = points.map((p) => p[1]);
  const zs = points.map((p) => p[2]);
  const lo = (a) => a.reduce((m, v) => Math.min(m, v), Infinity);  // not Math.min(...a): a long path overflows the stack
  const hi = (a) => a.reduce((m, v) => Math.max(m, v), -Infinity);
  const pad = 10;
  return { min: [lo(xs) - pad, lo(ys) - pad, Math.min(0, lo(zs))], max: [hi(xs) + pad, hi(ys) + pad, Math.max(10, hi(zs)) + 5] };
}

// world (x, y) -> canvas pixels, aspect kept, north up; a canvas no wider than its margins (mid-layout, a CI run
// caught one) gets scale 0, as a negative one makes a cylinder's radius negative and arc() throw
function transform(b, w, h, margin = 16, left = false) {
  const sx = (w - 2 * margin) / (b.max[0] - b.min[0]);
  const sy = (h - 2 * margin) / (b.max[1] - b.min[1]);
  const s = Math.max(0, Math.min(sx, sy));
  const ox = margin + (left ? 0 : (w - 2 * margin - s * (b.max[0] - b.min[0])) / 2);
  const oy = margin + (h - 2 * margin - s * (b.max[1] - b.min[1])) / 2;
  return { s, x: (x) => ox + (x - b.min[0]) * s, y: (y) => h - oy - (y - b.min[1]) * s };
}

const cache = new WeakMap();

function background(canvas, scene, b, T) {
  const key = `${canvas.width}x${canvas.height}:${scene ? scene.name + JSON.stringify(b) : JSON.stringify(b)}`;
  let c = cache.get(canvas);
  if (c && c.key === key) return c.img;
  const img = document.createElement("canvas");
  img.width = canvas.width;
  img.height = canvas.height;
  const g = img.getContext("2d");
  g.strokeStyle = COLORS.grid;
  g.lineWidth = 1;
  const step = niceStep((b.max[0] - b.min[0]) / 8);
  g.fillStyle = COLORS.muted;
  g.font = `${Math.round(11 * (window.devicePixelRatio || 1))}px system-ui`;
  for (let x = Math.ceil(b.min[0] / step) * step; x <= b.max[0]; x += step) {
    g.beginPath(); g.moveTo(T.x(x), T.y(b.min[1])); g.lineTo(T.x(x), T.y(b.max[1])); g.stroke();
    g.fillText(`${x}`, T.x(x) + 2, T.y(b.min[1]) - 3);
  }
  for (let y = Math.ceil(b.min[1] / step) * step; y <= b.max[1]; y += step) {
    g.beginPath(); g.moveTo(T.x(b.min[0]), T.y(y)); g.lineTo(T.x(b.max[0]), T.y(y)); g.stroke();
    g.fillText(`${y}`, T.x(b.min[0]) + 2, T.y(y) - 2);
  }
  if (scene) {
    fence(g, T, scene.geofence, T.s);
    for (const ob of scene.obstacles) {
      g.fillStyle = COLORS.obstacle;
      g.strokeStyle = COLORS.obstacleEdge;
      g.beginPath();
      if (ob.kind === "cylinder") {
        g.arc(T.x(ob.center[0]), T.y(ob.center[1]), ob.radius * T.s, 0, 2 * Math.PI);
      } else {
        g.rect(T.x(ob.min[0]), T.y(ob.max[1]), (ob.max[0] - ob.min[0]) * T.s, (ob.max[1] - ob.min[1]) * T.s);
      }
      g.fill(); g.stroke();
    }
    g.strokeStyle = COLORS.target;
    g.lineWidth = 2;
    g.beginPath();
    g.arc(T.x(scene.target[0]), T.y(scene.target[1]), 6, 0, 2 * Math.PI);
    g.moveTo(T.x(scene.target[0]) - 9, T.y(scene.target[1])); g.lineTo(T.x(scene.target[0]) + 9, T.y(scene.target[1]));
    g.moveTo(T.x(scene.target[0]), T.y(scene.target[1]) - 9); g.lineTo(T.x(scene.target[0]), T.y(scene.target[1]) + 9);
    g.stroke();
  }
  cache.set(canvas, { key, img });
  return img;
}

// the geofence, dashed: the inclusion polygon's walls and every exclusion, hatched faintly
function fence(g, T, gf, s) {
  if (!gf) return;
  const dpr = window.devicePixelRatio || 1;
  const ring = (pts) => { g.moveTo(T.x(pts[0][0]), T.y(pts[0][1])); for (const p of pts.slice(1)) g.lineTo(T.x(p[0]), T.y(p[1])); g.closePath(); };
  g.save();
  g.strokeStyle = COLORS.fence;
  g.lineWidth = 1.5 * dpr;
  g.setLineDash([6 * dpr, 4 * dpr]);
  if (gf.inclusion) { g.beginPath(); ring(gf.inclusion); g.stroke(); }
  for (const z of gf.exclusions) {
    g.beginPath();
    if (z.polygon) ring(z.polygon); else g.arc(T.x(z.center[0]), T.y(z.center[1]), z.radius * s, 0, 2 * Math.PI);
    g.globalAlpha = 0.18; g.fillStyle = COLORS.fence; g.fill(); g.globalAlpha = 1; g.stroke();
  }
  g.restore();
}

export function niceStep(raw) {
  const p = 10 ** Math.floor(Math.log10(Math.max(raw, 1e-9)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

// a polyline as subpaths of the current path: the caller strokes once for all of them
function addPolyline(g, pts, px, py) {
  if (pts.length < 2) return;
  g.moveTo(px(pts[0]), py(pts[0]));
  for (let k = 1; k < pts.length; k++) g.lineTo(px(pts[k]), py(pts[k]));
}

function polyline(g, pts, px, py) {
  g.beginPath();
  addPolyline(g, pts, px, py);
  g.stroke();
}

function byColor(items, color) {
  const out = new Map();
  for (const it of items) {
    const c = color(it);
    if (!out.has(c)) out.set(c, []);
    out.get(c).push(it);
  }
  return out;
}

// every vehicle's trail, one stroke per type colour
function trailLines(g, vehicles, trails, px, py) {
  for (const [color, vs] of byColor(vehicles.filter((v) => trails[v.sysid]), (v) => typeColor(v.type))) {
    g.strokeStyle = color;
    g.beginPath();
    for (const v of vs) addPolyline(g, trails[v.sysid], px, py);
    g.stroke();
  }
}

// arrowheads pointing along each heading (one path per colour), a cross for a lost vehicle; items {x, y, yaw, type, lost}
function glyphs(g, items, size, dpr) {
  const arrow = [[1.3, 0], [-0.8, 0.75], [-0.4, 0], [-0.8, -0.75]];
  g.strokeStyle = "#0b0f14";
  g.lineWidth = 1.5 * dpr;
  for (const [color, vs] of byColor(items.filter((v) => !v.lost), (v) => typeColor(v.type))) {
    g.fillStyle = color;
    g.beginPath();
    for (const v of vs) {
      const a = -(v.yaw ?? Math.PI / 2);  // ENU yaw, counter-clockwise from east; canvas y points down
      const [c, s] = [Math.cos(a) * size, Math.sin(a) * size];
      arrow.forEach(([u, w], k) => g[k ? "lineTo" : "moveTo"](v.x + u * c - w * s, v.y + u * s + w * c));
      g.closePath();
    }
    g.fill();
    g.stroke();
  }
  g.strokeStyle = COLORS.lost;
  g.lineWidth = 3 * dpr;
  g.beginPath();
  for (const v of items.filter((it) => it.lost)) {
    g.moveTo(v.x - size, v.y - size); g.lineTo(v.x + size, v.y + size);
    g.moveTo(v.x + size, v.y - size); g.lineTo(v.x - size, v.y + size);
  }
  g.stroke();
}

// a ring round the selected vehicle, in a colour nothing else on the canvas has
function ring(g, x, y, r, dpr) {
  g.strokeStyle = COLORS.selected;
  g.lineWidth = 2 * dpr;
  g.beginPath(); g.arc(x, y, r, 0, 2 * Math.PI); g.stroke();
}

// the scene (may be null), the vehicles [{sysid, type, pos, yaw, lost}], trails {sysid: [[x,y,z]...]},
// leader [x,y,z], leader trail, segment {leader: [...], vehicles: [[...]...]}, the selected sysid (or null); a replay's
// planned paths [[[x,y,z]...]...] (dashed) and its extent, the points the map must hold without a scene.
// Returns where each vehicle was drawn, in canvas pixels [{sysid, x, y}], the map's first and the close-up's after.
export function drawMap(canvas, args) {
  const { scene, vehicles } = args;
  const g = canvas.getContext("2d");
  const pts = vehicles.filter((v) => v.pos).map((v) => v.pos);
  const b = bounds(scene, args.extent || pts);
  const dpr = window.devicePixelRatio || 1;
  const T = transform(b, canvas.width, canvas.height, 16 * dpr, !!scene);  // a mission's map on the left
  g.clearRect(0, 0, canvas.width, canvas.height);
  g.drawImage(background(canvas, scene, b, T), 0, 0);
  const x0 = T.x(b.max[0]) + 24 * dpr;  // the close-up beside the map, where the canvas has room
  const size = Math.min(canvas.width - x0 - 8 * dpr, canvas.height - 16 * dpr);
  const close = scene && pts.length && size >= 120 * dpr;
  const drawn = overlay(g, T, args, 1, !close);
  return close ? drawn.concat(inset(g, args, pts, x0, 8 * dpr, size)) : drawn;
}

// a close-up of the formation beside the map: at the map's scale 2 m offsets are a few pixels
function inset(g, args, pts, x0, y0, size) {
  const dpr = window.devicePixelRatio || 1;
  const cx = pts.reduce((a, p) => a + p[0], 0) / pts.length;
  const cy = pts.reduce((a, p) => a + p[1], 0) / pts.length;
  const spread = Math.max(...pts.map((p) => Math.max(Math.abs(p[0] - cx), Math.abs(p[1] - cy))));
  const half = Math.max(6, spread + 4);
  const b = { min: [cx - half, cy - half], max: [cx + half, cy + half] };
  const s = (size - 2) / (2 * half);
  const T = { s, x: (x) => x0 + 1 + (x - b.min[0]) * s, y: (y) => y0 + size - 1 - (y - b.min[1]) * s };
  g.save();
  g.fillStyle = "#0b0f14";
  g.strokeStyle = COLORS.obstacleEdge;
  g.lineWidth = 1;
  g.fillRect(x0, y0, size, size);
  g.strokeRect(x0, y0, size, size);
  g.beginPath(); g.rect(x0, y0, size, size); g.clip();
  g.strokeStyle = COLORS.grid;
  const step = niceStep(half / 3);
  for (let x = Math.ceil(b.min[0] / step) * step; x <= b.max[0]; x += step) {
    g.beginPath(); g.moveTo(T.x(x), y0); g.lineTo(T.x(x), y0 + size); g.stroke();
  }
  for (let y = Math.ceil(b.min[1] / step) * step; y <= b.max[1]; y += step) {
    g.beginPath(); g.moveTo(x0, T.y(y)); g.lineTo(x0 + size, T.y(y)); g.stroke();
  }
  fence(g, T, args.scene.geofence, s);
  for (const ob of args.scene.obstacles) {
    g.fillStyle = COLORS.obstacle;
    g.beginPath();
    if (ob.kind === "cylinder") g.arc(T.x(ob.center[0]), T.y(ob.center[1]), ob.radius * s, 0, 2 * Math.PI);
    else g.rect(T.x(ob.min[0]), T.y(ob.max[1]), (ob.max[0] - ob.min[0]) * s, (ob.max[1] - ob.min[1]) * s);
    g.fill();
  }
  const drawn = overlay(g, T, args, 1.4, true);
  g.fillStyle = COLORS.muted;
  g.font = `${Math.round(11 * dpr)}px system-ui`;
  g.fillText(`close-up, grid ${step} m`, x0 + 6 * dpr, y0 + size - 6 * dpr);
  g.restore();
  return drawn;
}

function overlay(g, T, { vehicles, trails, leader, leaderTrail, segment, planned, selected }, scale, labels) {
  const dpr = window.devicePixelRatio || 1;
  const px = (p) => T.x(p[0]);
  const py = (p) => T.y(p[1]);
  if (planned) {
    g.strokeStyle = COLORS.segment;
    g.lineWidth = 1 * dpr;
    g.setLineDash([3 * dpr, 3 * dpr]);
    g.beginPath();
    for (const p of planned) addPolyline(g, p, px, py);
    g.stroke();
    g.setLineDash([]);
  }
  g.lineWidth = 1.5 * dpr;
  g.globalAlpha = COLORS.trail;
  trailLines(g, vehicles, trails, px, py);
  if (leaderTrail) { g.strokeStyle = COLORS.leader; g.setLineDash([4 * dpr, 4 * dpr]); polyline(g, leaderTrail, px, py); g.setLineDash([]); }
  g.globalAlpha = 1;
  if (segment) {
    g.strokeStyle = COLORS.segment;
    g.lineWidth = 3 * dpr;
    if (segment.leader) polyline(g, segment.leader, px, py);
    for (const s of segment.vehicles || []) polyline(g, s, px, py);
  }
  if (leader) {
    g.fillStyle = COLORS.leader;
    g.beginPath(); g.arc(px(leader), py(leader), 4 * dpr * scale, 0, 2 * Math.PI); g.fill();
    g.font = `${Math.round(11 * dpr)}px system-ui`;
    if (labels) g.fillText("leader", px(leader) + 7 * dpr, py(leader) + 12 * dpr);
  }
  const size = 6 * dpr * scale;
  const drawn = vehicles.filter((v) => v.pos).map((v) => ({ ...v, x: px(v.pos), y: py(v.pos) }));
  glyphs(g, drawn, size, dpr);
  const chosen = drawn.find((v) => v.sysid === selected);
  if (chosen) ring(g, chosen.x, chosen.y, 2.2 * size, dpr);
  if (labels) {  // the close-up names them
    g.font = `600 ${Math.round(11 * dpr)}px system-ui`;
    g.textAlign = "center";  // centred above its glyph: neighbours side by side keep their labels apart
    for (const lost of [false, true]) {
      g.fillStyle = lost ? COLORS.lost : COLORS.text;
      for (const v of drawn.filter((d) => d.lost === lost)) {
        g.fillText(v.type && drawn.length <= MANY ? `${v.sysid} ${v.type}` : `${v.sysid}`, v.x, v.y - 10 * dpr * scale);
        if (lost) g.fillText("LOST", v.x, v.y + 12 * dpr * scale + 8 * dpr);
      }
    }
    g.textAlign = "left";
  }
  return drawn.map((v) => ({ sysid: v.sysid, x: v.x, y: v.y }));
}

// side view: height against the distance along the start-to-target line (or east without a scene)
export function drawSide(canvas, { scene, vehicles, trails, leader, leaderTrail, selected }) {
  const g = canvas.getContext("2d");
  const w = canvas.width;
  const h = canvas.height;
  const dpr = window.devicePixelRatio || 1;
  let dir = [1, 0];
  let o = [0, 0];
  if (scene) {
    o = scene.leader_start;
    const d = [scene.target[0] - o[0], scene.target[1] - o[1]];
    const n = Math.hypot(d[0], d[1]) || 1;
    dir = [d[0] / n, d[1] / n];
  }
  const along = (p) => (p[0] - o[0]) * dir[0] + (p[1] - o[1]) * dir[1];
  const pts = vehicles.filter((v) => v.pos).map((v) => v.pos);
  let u0, u1, z0, z1;
  if (scene) {
    const m = scene.map;
    const corners = [[m.min[0], m.min[1]], [m.max[0], m.min[1]], [m.min[0], m.max[1]], [m.max[0], m.max[1]]].map(along);
    [u0, u1] = [Math.min(...corners), Math.max(...corners)];
    z0 = Math.max(m.min[2], -2);
    z1 = Math.min(m.max[2], Math.max(scene.target[2] + (scene.lift || 0) + 15, 30));
  } else {
    const us = pts.map(along);
    [u0, u1] = us.length ? [Math.min(...us) - 10, Math.max(...us) + 10] : [-20, 20];
    [z0, z1] = [-2, Math.max(15, ...pts.map((p) => p[2] + 5))];
  }
  const m = 16 * dpr;
  const X = (u) => m + (u - u0) / (u1 - u0) * (w - 2 * m);
  const Z = (z) => h - m - (z - z0) / (z1 - z0) * (h - 2 * m);
  g.clearRect(0, 0, w, h);
  g.strokeStyle = COLORS.grid;
  g.fillStyle = COLORS.muted;
  g.font = `${Math.round(11 * dpr)}px system-ui`;
  const zs = niceStep((z1 - z0) / 4);
  for (let z = Math.ceil(z0 / zs) * zs; z <= z1; z += zs) {
    g.beginPath(); g.moveTo(m, Z(z)); g.lineTo(w - m, Z(z)); g.stroke();
    g.fillText(`${z} m`, 2, Z(z) - 2);
  }
  if (scene) {
    g.fillStyle = COLORS.obstacle;
    for (const ob of scene.obstacles) {
      let a, b, lo, hi;
      if (ob.kind === "cylinder") {
        const c = along([ob.center[0], ob.center[1]]);
        [a, b, lo, hi] = [c - ob.radius, c + ob.radius, ob.bottom, ob.top];
      } else {
        const us = [[ob.min[0], ob.min[1]], [ob.max[0], ob.min[1]], [ob.min[0], ob.max[1]], [ob.max[0], ob.max[1]]].map(along);
        [a, b, lo, hi] = [Math.min(...us), Math.max(...us), ob.min[2], ob.max[2]];
      }
      g.globalAlpha = 0.55;
      g.fillRect(X(a), Z(Math.min(hi, z1)), X(b) - X(a), Z(Math.max(lo, z0)) - Z(Math.min(hi, z1)));
      g.globalAlpha = 1;
    }
    if (scene.geofence && scene.geofence.max_altitude != null && scene.geofence.max_altitude <= z1) {
      g.save(); g.strokeStyle = COLORS.fence; g.setLineDash([6 * dpr, 4 * dpr]);
      g.beginPath(); g.moveTo(m, Z(scene.geofence.max_altitude)); g.lineTo(w - m, Z(scene.geofence.max_altitude)); g.stroke();
      g.restore();
    }
    g.strokeStyle = COLORS.target;
    g.beginPath(); g.arc(X(along(scene.target)), Z(scene.target[2] + (scene.lift || 0)), 5 * dpr, 0, 2 * Math.PI); g.stroke();
  }
  const pu = (p) => X(along(p));
  const pz = (p) => Z(p[2]);
  g.lineWidth = 1.5 * dpr;
  g.globalAlpha = COLORS.trail;
  trailLines(g, vehicles, trails, pu, pz);
  if (leaderTrail) { g.strokeStyle = COLORS.leader; polyline(g, leaderTrail, pu, pz); }
  g.globalAlpha = 1;
  const dots = vehicles.filter((v) => v.pos);
  for (const [color, vs] of byColor(dots, (v) => (v.lost ? COLORS.lost : typeColor(v.type)))) {
    g.fillStyle = color;
    g.beginPath();
    for (const v of vs) { g.moveTo(pu(v.pos) + 4 * dpr, pz(v.pos)); g.arc(pu(v.pos), pz(v.pos), 4 * dpr, 0, 2 * Math.PI); }
    g.fill();
  }
  const chosen = dots.find((v) => v.sysid === selected);
  if (chosen) ring(g, pu(chosen.pos), pz(chosen.pos), 9 * dpr, dpr);
  if (leader) { g.fillStyle = COLORS.leader; g.beginPath(); g.arc(pu(leader), pz(leader), 4 * dpr, 0, 2 * Math.PI); g.fill(); }
}
