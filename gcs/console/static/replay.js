// The replay view: a recorded timeline (GET /missions/{id}/replay, POST /replays) scrubbed with a slider, played at
// 0.25x to 8x, its events a list that moves the cursor; the map shows the planned paths whole and the flown ones up
// to the cursor, the plot the formation error with the cursor line, the table each vehicle's state at the cursor.
// Positions at the cursor are interpolated linearly between the timeline's samples (10 a second).
import { drawMap, fit } from "./draw.js";
import { linePlot } from "./plots.js";

const $ = (id) => document.getElementById(id);
const fmt = (x, d = 1) => (x === null || x === undefined ? "-" : x.toFixed(d));

// the index k of the last sample at or before t (0 before the first)
function sampleAt(times, t) {
  let lo = 0;
  let hi = times.length - 1;
  while (lo < hi) {
    const mid = (lo + hi + 1) >> 1;
    if (times[mid] <= t) lo = mid; else hi = mid - 1;
  }
  return lo;
}

// rows[k] and rows[k + 1] (each [x, y, z] or null) weighed by w; null where either is unknown
function lerp(a, b, w) {
  if (!a || !b || a[0] === null || b[0] === null) return w < 0.5 ? a : b;
  return a.map((v, i) => v + (b[i] - v) * w);
}

// the runs of a vehicle's planned positions between the gaps where no setpoint was live
function runs(points) {
  const out = [];
  let cur = [];
  for (const p of points) {
    if (p && p[0] !== null) cur.push(p);
    else if (cur.length) { out.push(cur); cur = []; }
  }
  if (cur.length) out.push(cur);
  return out;
}

export class ReplayView {
  // scene(id) -> the mission's scene or null, for its obstacles and map
  constructor(scene) {
    this.scene = scene;
    this.tl = null;
    this.cursor = 0;
    this.playing = false;
    this.lastTick = null;
    this.dirty = false;
    this.selected = null;
    $("rp-play").addEventListener("click", () => this.toggle());
    $("rp-slider").addEventListener("input", () => this.seek(Number($("rp-slider").value), false));
    $("rp-close").addEventListener("click", () => this.close());
    $("rp-events").addEventListener("click", (ev) => {
      const b = ev.target.closest("button[data-t]");
      if (b) this.seek(Number(b.dataset.t));
    });
    $("replay").addEventListener("keydown", (ev) => {  // Space plays and pauses anywhere in the view but on a control
      if (ev.key === " " && !ev.target.closest("button, select, input")) { ev.preventDefault(); this.toggle(); }
    });
    window.addEventListener("resize", () => { this.dirty = true; });
  }

  // show a timeline: its title, the source's scene (null for a log from elsewhere)
  async open(tl, title, sceneId) {
    this.pause();
    this.tl = tl;
    const n = tl.sysids.length;
    this.paths = tl.sysids.map((_, k) => tl.positions.map((row) => row[k]));
    this.planned = tl.planned ? tl.sysids.flatMap((_, k) => runs(tl.planned.map((row) => row[k]))) : null;
    const all = this.paths.flat().concat(this.planned ? this.planned.flat() : []);
    const lo = [0, 1, 2].map((i) => all.reduce((m, p) => Math.min(m, p[i]), Infinity));
    const hi = [0, 1, 2].map((i) => all.reduce((m, p) => Math.max(m, p[i]), -Infinity));
    this.extent = [lo, hi];
    this.sceneData = sceneId ? await this.scene(sceneId) : null;
    const section = $("replay");
    section.hidden = false;
    section.dataset.startWall = String(tl.start_wall_s);
    $("rp-title").textContent = title;
    $("rp-frame").textContent = `${n} vehicle${n > 1 ? "s" : ""}, ${tl.duration_s.toFixed(1)} s, `
      + `a sample every ${tl.step_s} s; positions in ${tl.frame}`
      + (tl.warnings.length ? `; ${tl.warnings.join("; ")}` : "");
    const slider = $("rp-slider");
    slider.max = String(tl.duration_s);
    slider.step = String(tl.step_s);
    $("rp-events").replaceChildren(...tl.events.map((e) => {
      const li = document.createElement("li");
      const b = document.createElement("button");
      b.type = "button";
      b.className = `event ${e.kind}`;
      b.dataset.t = String(Math.min(Math.max(e.t, 0), tl.duration_s));
      b.dataset.kind = e.kind;
      b.textContent = `${e.t.toFixed(1)} s  ${e.kind}: ${e.text}`;
      li.append(b);
      return li;
    }));
    $("rp-no-events").hidden = tl.events.length > 0;
    this.rows = new Map();
    $("rp-table").tBodies[0].replaceChildren(...tl.vehicles.map((v) => {
      const tr = document.createElement("tr");
      tr.dataset.sysid = String(v.sysid);
      const cells = {};
      for (const f of ["sysid", "type", "mode", "state", "pos", "speed", "planned", "error"]) {
        const td = document.createElement("td");
        td.dataset.field = f;
        cells[f] = td;
        tr.append(td);
      }
      cells.sysid.textContent = String(v.sysid);
      cells.type.textContent = v.type || "-";
      this.rows.set(v.sysid, cells);
      return tr;
    }));
    this.seek(0);
    section.scrollIntoView({ block: "start" });
    $("rp-play").focus();
  }

  close() {
    this.pause();
    this.tl = null;
    $("replay").hidden = true;
  }

  seek(t, syncSlider = true) {
    if (!this.tl) return;
    this.cursor = Math.min(Math.max(t, 0), this.tl.duration_s);
    if (syncSlider) $("rp-slider").value = String(this.cursor);
    this.dirty = true;
  }

  toggle() { if (this.playing) this.pause(); else this.play(); }

  play() {
    if (!this.tl) return;
    if (this.cursor >= this.tl.duration_s) this.seek(0);
    this.playing = true;
    this.lastTick = null;
    $("rp-play").textContent = "Pause";
    $("rp-play").setAttribute("aria-pressed", "true");
  }

  pause() {
    this.playing = false;
    $("rp-play").textContent = "Play";
    $("rp-play").setAttribute("aria-pressed", "false");
  }

  // every display frame: the cursor advanced while playing, the view redrawn when it moved
  frame(now) {
    if (!this.tl) return;
    if (this.playing) {
      if (this.lastTick !== null) this.seek(this.cursor + (now - this.lastTick) / 1000 * Number($("rp-speed").value));
      this.lastTick = now;
      if (this.cursor >= this.tl.duration_s) this.pause();
    }
    if (this.dirty) {
      this.dirty = false;
      this.draw();
    }
  }

  // each vehicle at the cursor: position and planned position interpolated, speed, and its last state change
  at(t) {
    const tl = this.tl;
    const k = sampleAt(tl.t, t);
    const k1 = Math.min(k + 1, tl.t.length - 1);
    const w = k1 > k ? Math.min(Math.max((t - tl.t[k]) / (tl.t[k1] - tl.t[k]), 0), 1) : 0;
    return tl.vehicles.map((v, i) => {
      const state = v.states.filter((s) => s.t <= t).at(-1) || v.states[0] || {};
      const pos = lerp(tl.positions[k][i], tl.positions[k1][i], w);
      const planned = tl.planned ? lerp(tl.planned[k][i], tl.planned[k1][i], w) : null;
      const d = [tl.positions[k1][i][0] - tl.positions[k][i][0], tl.positions[k1][i][1] - tl.positions[k][i][1]];
      return { sysid: v.sysid, type: v.type, pos, planned, state, k,
        speed: tl.speed_mps[k][i] + (tl.speed_mps[k1][i] - tl.speed_mps[k][i]) * w,
        yaw: Math.hypot(...d) > 0.01 ? Math.atan2(d[1], d[0]) : undefined };
    });
  }

  draw() {
    const tl = this.tl;
    const t = this.cursor;
    const now = this.at(t);
    $("rp-time").textContent = `${t.toFixed(1)} / ${tl.duration_s.toFixed(1)} s`;
    $("rp-slider").setAttribute("aria-valuetext", `${t.toFixed(1)} seconds of ${tl.duration_s.toFixed(1)}`);
    $("rp-clock").textContent = new Date((tl.start_wall_s + t) * 1000).toISOString().slice(11, 22) + " UTC";
    for (const v of now) {
      const c = this.rows.get(v.sysid);
      const s = v.state;
      c.mode.textContent = s.mode || "-";
      c.state.textContent = s.lost ? "LOST" : s.mode ? `${s.armed ? "armed" : "disarmed"}, ${s.status}` : "-";
      c.pos.textContent = v.pos ? v.pos.map((x) => x.toFixed(2)).join(", ") : "-";
      c.pos.dataset.value = v.pos ? JSON.stringify(v.pos) : "";
      c.speed.textContent = fmt(v.speed, 2);
      c.planned.textContent = v.planned && v.planned[0] !== null ? v.planned.map((x) => x.toFixed(2)).join(", ") : "-";
      c.error.textContent = v.planned && v.planned[0] !== null && v.pos
        ? Math.hypot(...v.pos.map((x, i) => x - v.planned[i])).toFixed(2) : "-";
      c.state.parentElement.className = s.lost ? "lost" : "";
    }
    const k = now[0].k;
    const trails = Object.fromEntries(tl.sysids.map((s, i) => [s, this.paths[i].slice(0, k + 1).concat([now[i].pos])]));
    const vehicles = now.map((v) => ({ sysid: v.sysid, type: v.type, pos: v.pos, yaw: v.yaw, lost: !!v.state.lost }));
    const map = $("rp-map");
    fit(map);
    drawMap(map, { scene: this.sceneData, vehicles, trails, planned: this.planned, extent: this.extent,
      selected: this.selected });
    const plot = $("rp-formation");
    fit(plot);
    const tol = this.sceneData?.formation_tolerance_m ?? 0.5;
    linePlot(plot, { xLabel: "t (s)", yLabel: "m", cursor: t, limit: { y: tol, label: `${tol} m band` },
      empty: "no setpoints in the log: no formation error",
      series: tl.formation_error_m ? [{ label: "formation error (worst pair)", color: "#58a6ff", x: tl.t, y: tl.formation_error_m }] : [] });
  }
}
