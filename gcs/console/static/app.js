// The operator console: live view, fleet table, mission control and plots over the ground station's API.
import { ApiError, Unauthorized, download, get, post, telemetry, token } from "./api.js";
import { drawMap, drawSide, fit } from "./draw.js";
import { FleetTable, signingDetail } from "./fleet.js";
import { locate } from "./locate.js";
import { linePlot } from "./plots.js";
import { ReplayView } from "./replay.js";

const RATE = 15;            // Hz asked of the telemetry WebSocket (the console's bar: 10 updates a second)
const PLOT_PERIOD = 250;    // ms between plot redraws (plots change per planning cycle, 10 a second)
const TABLE_PERIOD = 200;   // ms between fleet-table refreshes (the map and side view follow every update)
const HIT_RADIUS = 12;      // CSS px from a vehicle's glyph within which a click on the map selects it
const MISSION_POLL = 2000;  // ms between mission-list refreshes
const MISSION_PAGE = 50;    // missions the list shows, newest first (GET /missions pages its summaries)
const CLIENT_TRAIL = 1500;  // points kept per vehicle outside a mission
const TRAIL_STEP = 0.2;     // m a vehicle moves before its trail outside a mission gets a point
const TERMINAL = new Set(["completed", "failed", "aborted", "interrupted"]);
const $ = (id) => document.getElementById(id);

const state = {
  views: [], texts: {}, missions: [], detail: null, live: new Map(), selected: null, follow: true, clientTrails: {},
  vehicle: null, drawn: [], dirty: true, plotsDirty: true, frames: [], rafDeltas: [], drawMs: [], lastRaf: null, connected: false,
};
window.gcsConsole = {  // for tests and the curious: measured rates, never needed by the page itself
  state,
  updateRate(windowS = 5) {
    const now = performance.now();
    const recent = state.frames.filter((t) => now - t <= windowS * 1000);
    return recent.length > 1 ? (recent.length - 1) / ((recent.at(-1) - recent[0]) / 1000) : 0;
  },
  frameTimes() { return state.rafDeltas.slice(); },
  drawTimes() { return state.drawMs.slice(); },  // ms to draw both views and the table, per telemetry update
  drawn() { return state.drawn.slice(); },  // where the map drew each vehicle, canvas pixels [{sysid, x, y}]
  resetFrameTimes() { state.rafDeltas.length = 0; state.drawMs.length = 0; state.lastRaf = null; },
};

// ------------------------------------------------------------------------------------------------ auth
let askingToken = null;
function askToken(refused) {
  if (askingToken) return askingToken;
  const dlg = $("token-dialog");
  $("token-error").hidden = !refused;
  $("signout").hidden = true;
  askingToken = new Promise((resolve) => {
    dlg.addEventListener("close", function once() {
      dlg.removeEventListener("close", once);
      token.set($("token").value.trim());
      $("token").value = "";
      askingToken = null;
      resolve();
    });
  });
  dlg.showModal();
  return askingToken;
}

async function authorised(fn) {
  for (;;) {
    try {
      return await fn();
    } catch (e) {
      if (!(e instanceof Unauthorized)) throw e;
      const had = token.get() !== "";
      token.clear();
      await askToken(had);
    }
  }
}

// ------------------------------------------------------------------------------------------------ telemetry
function onFrame(f) {
  state.frames.push(performance.now());
  if (state.frames.length > 400) state.frames.splice(0, 200);
  state.views = f.views || [];
  state.texts = Object.fromEntries((f.vehicles || []).map((v) => [v.sysid, v.statustexts?.at(-1)?.text || ""]));
  for (const v of state.views) {
    if (!v.pos) continue;
    const tr = (state.clientTrails[v.sysid] ||= []);
    const last = tr.at(-1);
    if (last && Math.hypot(v.pos[0] - last[0], v.pos[1] - last[1], v.pos[2] - last[2]) < TRAIL_STEP) continue;
    tr.push(v.pos);
    if (tr.length > CLIENT_TRAIL) tr.splice(0, tr.length - CLIENT_TRAIL);
  }
  for (const m of f.live || []) mergeLive(m);
  let changed = false;
  for (const m of f.missions || []) {
    const row = state.missions.find((r) => r.id === m.id);
    if (row && row.state !== m.state) { row.state = m.state; changed = true; }
    if (row) row.progress = m.progress;
  }
  if (changed) refreshMissions();
  if (state.follow) {
    const newest = (f.live || []).at(-1);
    if (newest && newest.id !== state.selected && !TERMINAL.has(newest.state)) select(newest.id, true);
  }
  state.dirty = true;
  renderDetail();
}

function mergeLive(m) {
  let L = state.live.get(m.id);
  if (!L || m.reset) {
    L = { scene: L?.scene, costs: [], cycleMs: [], leaderTrail: [], t: [], trails: null, formErr: [], trackErr: [] };
    state.live.set(m.id, L);
  }
  Object.assign(L, { state: m.state, reason: m.reason, progress: m.progress });
  if (m.scene) L.scene = m.scene;
  if (m.cycles) {
    L.costs.push(...m.cycles.costs);
    L.cycleMs.push(...m.cycles.cycle_ms);
    L.leaderTrail.push(...m.cycles.leader);
    state.plotsDirty = true;
  }
  if (m.samples) {
    const s = m.samples;
    L.trails ||= s.pos[0].map(() => []);
    for (const row of s.pos) row.forEach((p, k) => L.trails[k].push(p));
    L.t.push(...s.t);
    L.formErr.push(...s.formation_error_m);
    L.trackErr.push(...s.tracking_error_m);
    state.plotsDirty = true;
  }
  L.leader = m.leader || null;
  L.segment = m.segment || null;
}

function setLink(kind, text) {
  const el = $("link-status");
  el.className = `badge ${kind}`;
  el.textContent = text;
}

function connect() {
  telemetry(RATE, onFrame, async (s) => {
    state.connected = s === "open";
    if (s === "open") setLink("ok", "connected");
    else if (s === "refused") {
      setLink("bad", "token refused");
      token.clear();
      await askToken(true);
      connect();
    } else setLink("bad", "disconnected: reconnecting");
  });
}

// ------------------------------------------------------------------------------------------------ missions
function notice(text) {
  const el = $("notice");
  el.hidden = !text;
  el.textContent = text || "";
}

// the newest page of summaries (cheap, polled); the selected mission's whole record (result, reason) only when it
// is selected or its state changes
async function refreshMissions() {
  try {
    state.missions = (await authorised(() => get(`/missions?limit=${MISSION_PAGE}`))).missions;
  } catch (e) {
    notice(`could not list missions: ${e.message}`);
    return;
  }
  const body = $("mission-table").tBodies[0];
  body.replaceChildren(...state.missions.map((m) => {
    const tr = document.createElement("tr");
    tr.dataset.id = m.id;
    if (m.id === state.selected) tr.className = "selected";
    const cells = [m.name, m.id.slice(0, 8), null, m.created_at.replace("T", " ").slice(0, 19)];
    cells.forEach((c, k) => {
      const td = document.createElement("td");
      if (k === 1) td.title = m.id;
      if (k === 2) { const b = document.createElement("span"); b.className = `badge ${m.state}`; b.textContent = m.state; td.append(b); }
      else td.textContent = c;
      tr.append(td);
    });
    const td = document.createElement("td");
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = "Show";
    b.setAttribute("aria-label", `Show mission ${m.id} (${m.name})`);
    b.addEventListener("click", () => { state.follow = false; select(m.id); });
    td.append(b);
    tr.append(td);
    return tr;
  }));
  if (!state.selected && state.missions.length) select(state.missions[0].id, true);
  const row = state.missions.find((r) => r.id === state.selected);
  // an interrupted mission's detail says where its vehicles are now: read again at every refresh
  if (row && state.detail?.id === row.id && (state.detail.state !== row.state || state.detail.recording !== row.recording
    || row.state === "interrupted")) {
    await loadDetail(row.id);
  }
  renderDetail();
}

async function loadDetail(id) {
  try {
    const m = await authorised(() => get(`/missions/${id}`));
    if (state.selected === id) state.detail = m;
  } catch (e) { notice(`could not read mission ${id}: ${e.message}`); }
}

async function select(id, auto = false) {
  state.selected = id;
  if (!auto) state.follow = false;
  if (state.detail?.id !== id) { state.detail = null; await loadDetail(id); }
  for (const tr of $("mission-table").tBodies[0].rows) tr.className = tr.dataset.id === id ? "selected" : "";
  if (!state.live.get(id)?.scene) {
    try {
      const scene = await authorised(() => get(`/missions/${id}/scene`));
      const L = state.live.get(id) || { costs: [], cycleMs: [], leaderTrail: [], t: [], trails: null, formErr: [], trackErr: [] };
      L.scene ||= scene;
      state.live.set(id, L);
    } catch (e) { /* a mission without a scene: nothing to draw */ }
  }
  state.dirty = state.plotsDirty = true;
  renderDetail();
}

const RESULT_ROWS = [
  ["reached_target", "reached target", (v) => (v ? "yes" : "no")],
  ["collision", "collision", (v) => (v ? "yes" : "no")],
  ["vehicle_contact", "two vehicles touched", (v) => (v ? "yes" : "no")],
  ["under_safety_distance", "under safety distance", (v) => (v ? "yes" : "no")],
  ["min_obstacle_clearance_m", "least clearance (m)", (v) => (v == null ? "no obstacles" : v.toFixed(2))],
  ["min_vehicle_distance_m", "least vehicle distance (m)", (v) => v.toFixed(2)],
  ["mean_speed_mps", "mean speed (m/s)", (v) => v.toFixed(2)],
  ["tracking_error_m", "tracking error (m)", (v) => v.toFixed(3)],
  ["formation_stability", "formation stability", (v) => `${(100 * v).toFixed(1)} %`],
  ["flight_time_s", "flight time (s)", (v) => v.toFixed(1)],
  ["path_length_m", "path length (m)", (v) => v.toFixed(1)],
  ["planning_cycle_ms", "planning cycle (ms)", (v) => `p50 ${v.p50.toFixed(1)}, p95 ${v.p95.toFixed(1)}, max ${v.max.toFixed(1)}`],
  ["planning_cycle_cpu_ms", "its processor time (ms)", (v) => `p50 ${v.p50.toFixed(1)}, p95 ${v.p95.toFixed(1)}, max ${v.max.toFixed(1)}`],
  ["late_cycles", "late cycles", (v) => `${v}`],
];

function renderDetail() {
  const summary = state.missions.find((r) => r.id === state.selected);
  const detail = state.detail?.id === state.selected ? state.detail : null;
  const m = summary || detail ? { ...detail, ...summary } : null;  // the summary's state is the newer
  $("detail").hidden = !m;
  if (!m) return;
  const L = state.live.get(m.id);
  const st = TERMINAL.has(m.state) ? m.state : L?.state || m.state;
  const p = L?.progress || m.progress;
  $("d-id").textContent = `${m.name} (${m.id})`;
  const badge = $("d-state");
  badge.textContent = st;
  badge.className = `badge ${st}`;
  $("d-reason").textContent = m.reason || L?.reason || "";
  $("d-phase").textContent = p ? `${p.phase}, cycle ${p.cycles}, ${p.to_go_m === null ? "-" : p.to_go_m.toFixed(1) + " m to go"}` : "";
  $("d-progress").value = p ? p.fraction : TERMINAL.has(st) ? (st === "completed" ? 1 : 0) : 0;
  $("d-changes").replaceChildren(...formationChanges(p).map((text) => {
    const li = document.createElement("li");
    li.textContent = text;
    return li;
  }));
  $("start").disabled = st !== "queued";
  $("abort").disabled = TERMINAL.has(st);
  $("pause").disabled = st !== "flying";
  $("resume").disabled = st !== "paused" && st !== "interrupted";
  $("d-return").hidden = st !== "interrupted";
  $("d-vehicles").hidden = !(st === "interrupted" && m.vehicles);
  $("d-vehicles").replaceChildren(...(st === "interrupted" && m.vehicles || []).map((v) => {
    const li = document.createElement("li");
    li.textContent = whereabouts(v);
    return li;
  }));
  const done = TERMINAL.has(m.state) && m.recording;
  $("dl-tlog").hidden = $("dl-json").hidden = $("replay-open").hidden = !done;
  const table = $("result");
  table.hidden = !m.result;
  if (m.result && table.dataset.id !== m.id) {
    table.dataset.id = m.id;
    table.tBodies[0].replaceChildren(...RESULT_ROWS.filter(([k]) => k in m.result).map(([k, label, fmt]) => {
      const tr = document.createElement("tr");
      const th = document.createElement("th");
      th.scope = "row";
      th.textContent = label;
      const td = document.createElement("td");
      td.textContent = fmt(m.result[k]);
      td.dataset.key = k;
      tr.append(th, td);
      return tr;
    }));
  }
}

// the vehicles that left the formation and those asked to join it, one line each
function formationChanges(p) {
  if (!p) return [];
  const left = (p.departed || []).map((d) => `vehicle ${d.sysid} left at ${d.at_s.toFixed(1)} s: ${d.why}`);
  const silent = (p.silent || []).map((s) => `vehicle ${s.sysid} silent since ${s.since_s.toFixed(1)} s`);
  const back = (p.recovered || []).map((r) =>
    `vehicle ${r.sysid} heard again at ${r.at_s.toFixed(1)} s after ${r.silent_s.toFixed(1)} s silent`);
  const joins = (p.joins || []).map((j) =>
    j.phase === "joined" ? `vehicle ${j.sysid} joined at ${j.at_s.toFixed(1)} s`
      : j.phase === "failed" ? `vehicle ${j.sysid} could not join: ${j.why}`
        : `vehicle ${j.sysid} joining: ${j.phase}`);
  return [...silent, ...back, ...left, ...joins];
}

// where a vehicle of an interrupted mission is, as last heard
function whereabouts(v) {
  if (!v.heard) return `vehicle ${v.sysid}: never heard since the station started`;
  const where = v.pos ? ` at (${v.pos.map((x) => x.toFixed(1)).join(", ")}) m, ${v.height_m.toFixed(1)} m over its home` : ", no position yet";
  const lost = v.lost ? ` — lost: ${v.lost}` : "";
  return `vehicle ${v.sysid}: ${v.in_air ? "in the air" : v.armed ? "armed on the ground" : "landed"}, ${v.mode}${where}${lost}`;
}

// a fleet command's answer: who acknowledged, who did not and why
async function commandFleet(path) {
  const out = $("fleet-outcome");
  out.textContent = "";
  try {
    const a = await authorised(() => post(`/${path}`));
    const failed = a.failed.map((f) => `${f.sysid} (${f.why})`).join(", ");
    out.textContent = `${path.slice(6)}: ${a.acknowledged.length} acknowledged in ${a.seconds.toFixed(2)} s` +
      (failed ? `; failed: ${failed}` : "") + (a.skipped.length ? `; ${a.skipped.length} skipped (on the ground or lost)` : "");
  } catch (e) {
    out.textContent = `${path.slice(6)} refused: ${e instanceof ApiError ? e.detail : e.message}`;
  }
  refreshMissions();
}

async function act(verb) {
  const id = state.selected;
  notice("");
  try {
    await authorised(() => post(`/missions/${id}/${verb}`));
    state.follow = true;
  } catch (e) {
    notice(`${verb} refused: ${e instanceof ApiError ? e.detail : e.message}`);
  }
  refreshMissions();
}

// what each confirmed action asks: its question, what it does, the answers to go ahead and to keep things as they are
const CONFIRM = {
  "fleet/return": ["Return every vehicle", "Every armed vehicle flies home at its own altitude and lands; a mission flying ends first.", "Return all", "Cancel"],
  "fleet/land": ["Land every vehicle", "Every armed vehicle lands where it is; a mission flying ends first.", "Land all", "Cancel"],
  abort: ["Abort mission", "Every vehicle of the mission still answering is told to hold (or to land, for a landing mission).", "Abort mission", "Keep flying"],
  pause: ["Pause mission", "Every vehicle brakes and holds its place in the formation until you resume.", "Pause", "Keep flying"],
  resume: ["Resume mission", "The formation flies on to its target from where it holds.", "Resume", "Stay paused"],
  "resume-interrupted": ["Resume interrupted mission", "The station takes the vehicles back into OFFBOARD where they are (or takes off again if all landed at their starts) and flies the mission on to its target from there.", "Resume", "Leave them"],
};

// ``key``: which question of CONFIRM asks for ``verb`` (by default its own)
function confirmThen(verb, key = verb) {
  const [question, what, ok, cancel] = CONFIRM[key];
  const fleet = verb.startsWith("fleet/");
  const dlg = $("confirm-dialog");
  $("confirm-h").textContent = fleet ? `${question}?` : `${question} ${state.selected}?`;
  $("confirm-text").textContent = what;
  $("confirm-ok").textContent = ok;
  $("confirm-ok").className = verb === "abort" || fleet ? "danger" : "";
  $("confirm-cancel").textContent = cancel;
  dlg.returnValue = "";
  dlg.addEventListener("close", function once() {
    dlg.removeEventListener("close", once);
    if (dlg.returnValue === "confirm") (fleet ? commandFleet : act)(verb);
  });
  dlg.showModal();
}

// ------------------------------------------------------------------------------------------------ upload
function showErrors(text, errors) {
  const box = $("errors");
  box.replaceChildren();
  if (!errors) return;
  const lines = text.split("\n");
  const at = new Map();
  for (const e of errors) {
    const k = locate(text, e.loc);
    if (!at.has(k)) at.set(k, []);
    at.get(k).push(e);
  }
  const head = document.createElement("p");
  head.className = "error";
  head.setAttribute("role", "alert");
  head.textContent = `The server refused this scenario: ${errors.length} problem${errors.length > 1 ? "s" : ""}, shown at ${errors.length > 1 ? "their fields" : "its field"} below.`;
  const view = document.createElement("div");
  view.className = "doc-view";
  view.setAttribute("aria-label", "The document with the server's errors at their fields");
  lines.forEach((line, k) => {
    const div = document.createElement("div");
    div.className = at.has(k) ? "doc-line bad" : "doc-line";
    div.dataset.line = String(k + 1);
    const no = document.createElement("span");
    no.className = "no";
    no.textContent = String(k + 1);
    div.append(no, line);
    view.append(div);
    for (const e of at.get(k) || []) {
      const msg = document.createElement("div");
      msg.className = "field-error";
      msg.dataset.loc = e.loc;
      msg.dataset.line = String(k + 1);
      msg.textContent = `${e.loc || "(document)"}: ${e.msg}`;
      view.append(msg);
    }
  });
  box.append(head, view);
  const first = view.querySelector(".doc-line.bad");
  if (first) view.scrollTop = Math.max(0, first.offsetTop - view.offsetTop - 40);
}

async function upload(ev) {
  ev.preventDefault();
  const text = $("doc").value;
  notice("");
  if (!text.trim()) { showErrors(text, [{ loc: "", msg: "the document is empty: choose a file or paste a scenario" }]); return; }
  const type = /^\s*[{[]/.test(text) ? "application/json" : "application/yaml";
  const btn = $("upload-btn");
  btn.disabled = true;
  try {
    const land = $("land").checked ? "?land=true" : "";
    const r = await authorised(() => post(`/missions${land}`, text, type));
    showErrors(text, null);
    const ok = document.createElement("p");
    ok.setAttribute("role", "status");
    ok.textContent = `Uploaded as mission ${r.id} (${r.state}).`;
    $("errors").append(ok);
    await refreshMissions();
    state.follow = false;
    select(r.id);
  } catch (e) {
    if (e instanceof ApiError && e.status === 422 && Array.isArray(e.detail)) showErrors(text, e.detail);
    else showErrors(text, [{ loc: "", msg: e.message }]);
  } finally {
    btn.disabled = false;
  }
}

// ------------------------------------------------------------------------------------------------ vehicles
const fleet = new FleetTable($("fleet-table"), $("fleet-filter"), (sysid) => {
  state.vehicle = sysid;
  state.dirty = true;
  renderVehicleDetail();
});

function renderVehicles() {
  fleet.update(state.views);
  const n = state.views.length;
  const shown = fleet.shown();
  const count = `${n} heard, ${state.views.filter((v) => v.lost).length} lost${shown < n ? `, ${shown} shown` : ""}`;
  if ($("fleet-count").textContent !== count) $("fleet-count").textContent = count;
  renderVehicleDetail();
}

// what the vehicle's link dropped, by kind: undecodable (noise, truncated, bad CRC, malformed) and replayed input,
// and messages in the vehicle's name from another address
function badInput(v) {
  const kinds = Object.entries(v.bad_input || {}).filter(([, n]) => n).map(([k, n]) => `${n} ${k.replace("_", " ")}`);
  if (v.spoofed) kinds.push(`${v.spoofed} spoofed`);
  return kinds.join(", ") || "none";
}

// what the table has no column for, of the selected vehicle
function renderVehicleDetail() {
  const v = state.views.find((x) => x.sysid === state.vehicle);
  const text = v ? `Vehicle ${v.sysid}${v.type ? ` (${v.type})` : ""}${v.mission ? ` in mission ${v.mission}` : ""}: `
    + `battery ${v.battery_v === null ? "-" : v.battery_v.toFixed(2)} V, ${v.received} messages received, `
    + `link input dropped: ${badInput(v)}; signing: ${signingDetail(v)}; last message: ${state.texts[v.sysid] || "-"}`
    : "Select a vehicle (its row, or its glyph on the map) to highlight it on the map and the side view.";
  if ($("vehicle-detail").textContent !== text) $("vehicle-detail").textContent = text;
}

function clickMap(ev) {
  const canvas = $("map");
  const k = canvas.width / canvas.clientWidth;
  const [x, y] = [ev.offsetX * k, ev.offsetY * k];
  let best = null;
  let within = HIT_RADIUS * k;
  for (const d of state.drawn) {
    const r = Math.hypot(d.x - x, d.y - y);
    if (r < within) [best, within] = [d, r];
  }
  if (best) fleet.select(best.sysid);
}

// ------------------------------------------------------------------------------------------------ drawing
function currentLive() {
  return state.selected ? state.live.get(state.selected) : null;
}

function drawViews() {
  const L = currentLive();
  const scene = L?.scene || null;
  const inMission = new Set(scene ? scene.vehicles.map((v) => v.sysid) : []);
  const trails = {};
  for (const v of state.views) {
    const idx = scene ? scene.vehicles.findIndex((s) => s.sysid === v.sysid) : -1;
    trails[v.sysid] = idx >= 0 && L.trails ? L.trails[idx] : inMission.has(v.sysid) ? [] : state.clientTrails[v.sysid];
  }
  const vehicles = state.views.map((v) => ({ ...v, type: v.type || scene?.vehicles.find((s) => s.sysid === v.sysid)?.type }));
  const live = L && !TERMINAL.has(L.state);
  const args = { scene, vehicles, trails, leader: L?.leader, leaderTrail: L?.leaderTrail, segment: live ? L.segment : null,
    selected: state.vehicle };
  fit($("map"));
  state.drawn = drawMap($("map"), args);
  fit($("side"));
  drawSide($("side"), args);
  $("scene-name").textContent = scene ? `: ${scene.name}` : "";
}

function drawPlots() {
  const L = currentLive() || { costs: [], cycleMs: [], t: [], formErr: [], trackErr: [] };
  const k = L.costs.map((_, i) => i + 1);
  for (const id of ["plot-costs", "plot-formation", "plot-cycle"]) fit($(id));
  const colors = ["#58a6ff", "#ffa657", "#7ee787", "#d2a8ff"];
  linePlot($("plot-costs"), { xLabel: "cycle", yLabel: "cost (log)", logY: true,
    series: [0, 1, 2, 3].map((j) => ({ label: `J${j + 1}`, color: colors[j], x: k, y: L.costs.map((c) => c[j]) })) });
  const tol = L.scene?.formation_tolerance_m ?? 0.5;
  linePlot($("plot-formation"), { xLabel: "t (s)", yLabel: "m", limit: { y: tol, label: `${tol} m band` },
    series: [{ label: "formation (worst pair)", color: "#58a6ff", x: L.t, y: L.formErr },
      { label: "tracking (worst)", color: "#ffa657", x: L.t, y: L.trackErr }] });
  const budget = L.scene?.cycle_budget_ms ?? 100;
  linePlot($("plot-cycle"), { xLabel: "cycle", yLabel: "ms", limit: { y: budget, label: `${budget} ms budget` },
    series: [{ label: "planning cycle", color: "#7ee787", x: k, y: L.cycleMs }] });
}

// ------------------------------------------------------------------------------------------------ replay
const replay = new ReplayView(async (id) => {
  try { return await authorised(() => get(`/missions/${id}/scene`)); } catch (e) { return null; }
});

function replayError(text) {
  $("rp-error").hidden = !text;
  $("rp-error").textContent = text || "";
}

async function replayMission(id) {
  replayError("");
  const name = state.missions.find((r) => r.id === id)?.name || id;
  try {
    replay.open(await authorised(() => get(`/missions/${id}/replay`)), `mission ${name} (${id})`, id);
  } catch (e) {
    replayError(`cannot replay mission ${id}: ${e instanceof ApiError ? e.detail : e.message}`);
  }
}

async function replayFile() {
  const f = $("tlog-file").files[0];
  if (!f) return;
  replayError("");
  try {
    replay.open(await authorised(() => post("/replays", f, "application/octet-stream")), f.name, null);
  } catch (e) {
    replayError(`cannot replay ${f.name}: ${e instanceof ApiError ? e.detail : e.message}`);
  }
  $("tlog-file").value = "";
}

let lastPlot = 0;
let lastTable = -Infinity;
function frame(t) {
  if (state.lastRaf !== null) {
    state.rafDeltas.push(t - state.lastRaf);
    if (state.rafDeltas.length > 20000) state.rafDeltas.splice(0, 10000);
  }
  state.lastRaf = t;
  if (state.dirty) {
    state.dirty = false;
    const t0 = performance.now();
    drawViews();
    if (t - lastTable >= TABLE_PERIOD) {  // text that changes every update would re-lay the page out 15 times a second
      lastTable = t;
      renderVehicles();
    }
    state.drawMs.push(performance.now() - t0);
    if (state.drawMs.length > 20000) state.drawMs.splice(0, 10000);
  }
  if (state.plotsDirty && t - lastPlot >= PLOT_PERIOD) {
    state.plotsDirty = false;
    lastPlot = t;
    drawPlots();
  }
  replay.frame(t);
  requestAnimationFrame(frame);
}

setInterval(() => {
  const r = window.gcsConsole.updateRate(3);
  $("rate").textContent = `${r.toFixed(1)} updates/s`;
  $("clock").textContent = new Date().toISOString().slice(11, 19) + " UTC";
  if (state.frames.length && performance.now() - state.frames.at(-1) > 2000 && state.connected) setLink("warn", "telemetry stalled");
}, 1000);

// ------------------------------------------------------------------------------------------------ start
async function main() {
  for (const [id, aspect] of [["map", 0.55], ["side", 0.2], ["plot-costs", 0.45], ["plot-formation", 0.45], ["plot-cycle", 0.45],
    ["rp-map", 0.55], ["rp-formation", 0.25]]) {
    $(id).dataset.aspect = String(aspect);
  }
  $("upload").addEventListener("submit", upload);
  $("file").addEventListener("change", async () => {
    const f = $("file").files[0];
    if (f) $("doc").value = await f.text();
  });
  $("start").addEventListener("click", () => act("start"));
  $("abort").addEventListener("click", () => confirmThen("abort"));
  $("pause").addEventListener("click", () => confirmThen("pause"));
  $("resume").addEventListener("click", () => confirmThen("resume", state.detail?.state === "interrupted" ? "resume-interrupted" : "resume"));
  $("d-return").addEventListener("click", () => confirmThen("fleet/return"));
  $("fleet-return").addEventListener("click", () => confirmThen("fleet/return"));
  $("fleet-land").addEventListener("click", () => confirmThen("fleet/land"));
  $("map").addEventListener("click", clickMap);
  $("replay-open").addEventListener("click", () => replayMission(state.selected));
  $("tlog-file").addEventListener("change", replayFile);
  $("signout").addEventListener("click", () => { token.clear(); location.reload(); });
  $("dl-tlog").addEventListener("click", (ev) => { ev.preventDefault(); download(`/missions/${state.selected}/files/flight.tlog`, `${state.selected}-flight.tlog`).catch((e) => notice(e.message)); });
  $("dl-json").addEventListener("click", (ev) => { ev.preventDefault(); download(`/missions/${state.selected}/files/result.json`, `${state.selected}-result.json`).catch((e) => notice(e.message)); });
  window.addEventListener("resize", () => { state.dirty = state.plotsDirty = true; });
  requestAnimationFrame(frame);
  await authorised(() => get("/health"));
  $("signout").hidden = !token.get();
  connect();
  await refreshMissions();
  setInterval(refreshMissions, MISSION_POLL);
}

main().catch((e) => notice(`console failed to start: ${e.message}`));
