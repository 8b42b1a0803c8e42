// The fleet table: one row per vehicle, its cells written in place only when their text changes; sorted by a
// column (numbers as numbers, unknown values last either way) and filtered by text; one row selected at a time,
// by click or keyboard (arrow keys move between rows, Enter or Space selects).
const SORT_PERIOD = 1000;  // ms between re-sorts as the values change (a click or the filter re-sorts at once)

const fmt = (x, d = 1) => (x === null || x === undefined ? "-" : x.toFixed(d));

function stateText(v) {
  if (v.lost) return "LOST";
  const flags = [v.landed.replace("_", " "), v.armed ? "armed" : "disarmed"];
  if (!["standby", "active"].includes(v.status)) flags.push(v.status);  // critical, emergency, boot, ...
  return flags.join(", ");
}

// the link's MAVLink 2 signing in a few words: "rejecting" while nothing of the vehicle has passed the key
function signingText(v) {
  const s = v.signing;
  if (!s || !s.signed) return "unsigned";
  if (s.rejected && !s.accepted) return `rejecting: ${s.last_rejection.reason} (${s.rejected})`;
  return `signed ${s.key_id}${s.rejected ? `, ${s.rejected} rejected` : ""}`;
}

// the signing's figures, for the cell's title and the selected vehicle's detail
export function signingDetail(v) {
  const s = v.signing;
  if (!s || !s.signed) return "link not signed";
  const last = s.last_rejection;
  return `key ${s.key_id}: ${s.accepted} signed messages accepted, ${s.rejected} rejected`
    + (last ? `, the last as ${last.reason} at ${new Date(last.at * 1000).toLocaleTimeString()}` : "");
}

// PX4's BAT_LOW_THR and BAT_CRIT_THR defaults (%): a charge at or below them is shown low, or critical
export const BATTERY_LOW = 15, BATTERY_CRITICAL = 7;

export function batteryTone(v) {
  if (v.battery_pct === null || v.battery_pct === undefined) return "";
  return v.battery_pct <= BATTERY_CRITICAL ? "critical" : v.battery_pct <= BATTERY_LOW ? "low" : "";
}

// key, header, the value sorted by (numbers sort numerically, null last), the cell's text (and title and tone, if
// any: the tone is the cell's data-tone, which the style sheet colours)
export const COLUMNS = [
  { key: "sysid", label: "Sysid", value: (v) => v.sysid, text: (v) => String(v.sysid) },
  { key: "type", label: "Type", value: (v) => v.type, text: (v) => v.type || "-" },
  { key: "state", label: "State", value: stateText, text: stateText },
  { key: "mode", label: "Mode", value: (v) => v.mode, text: (v) => v.mode },
  { key: "battery", label: "Battery (%)", value: (v) => v.battery_pct, text: (v) => (v.battery_pct === null ? "-" : String(v.battery_pct)), tone: batteryTone },
  { key: "loss", label: "Loss (%)", value: (v) => (v.packet_loss === null ? null : 100 * v.packet_loss), text: (v) => (v.packet_loss === null ? "-" : fmt(100 * v.packet_loss)) },
  { key: "heard", label: "Heard (s ago)", value: (v) => v.heartbeat_age_s, text: (v) => (v.heartbeat_age_s === null ? "never" : fmt(v.heartbeat_age_s)) },
  { key: "error", label: "Error (m)", value: (v) => v.tracking_error_m, text: (v) => fmt(v.tracking_error_m, 2) },
  { key: "obstacle", label: "Obstacle (m)", value: (v) => v.clearance_m, text: (v) => fmt(v.clearance_m, 2) },
  { key: "vehicle", label: "Nearest vehicle (m)", value: (v) => v.nearest_vehicle_m, text: (v) => fmt(v.nearest_vehicle_m, 2) },
  { key: "signing", label: "Signing", value: signingText, text: signingText, title: signingDetail },
  { key: "pos", label: "Position (m)", value: null, text: (v) => (v.pos ? v.pos.map((x) => x.toFixed(1)).join(", ") : "-") },
];
const FILTERED = ["sysid", "type", "state", "mode", "signing"];  // what the filter text matches

function compare(a, b) {
  if (a === b) return 0;
  if (a === null || a === undefined) return 1;
  if (b === null || b === undefined) return -1;
  return typeof a === "number" && typeof b === "number" ? a - b : String(a).localeCompare(String(b), "en", { numeric: true });
}

export class FleetTable {
  // table: the <table> (with an empty tbody), filter: the text <input>, onSelect(sysid or null)
  constructor(table, filter, onSelect) {
    this.table = table;
    this.body = table.tBodies[0];
    this.filter = filter;
    this.onSelect = onSelect;
    this.rows = new Map();  // sysid -> {tr, cells, text, view}
    this.sort = { key: "sysid", dir: 1 };
    this.selected = null;
    this.lastSort = -Infinity;
    this.headers = new Map();
    const tr = table.tHead.rows[0];
    for (const col of COLUMNS) {
      const th = document.createElement("th");
      th.scope = "col";
      th.dataset.key = col.key;
      if (col.value) {
        const b = document.createElement("button");
        b.type = "button";
        b.className = "sort";
        b.textContent = col.label;
        b.addEventListener("click", () => this.sortBy(col.key));
        th.append(b);
      } else th.textContent = col.label;
      this.headers.set(col.key, th);
      tr.append(th);
    }
    filter.addEventListener("input", () => this.render());
    this.body.addEventListener("click", (ev) => {
      const row = ev.target.closest("tr");
      if (row) this.select(Number(row.dataset.sysid));
    });
    this.body.addEventListener("keydown", (ev) => this.key(ev));
    this.showSort();
  }

  sortBy(key) {
    this.sort = { key, dir: this.sort.key === key ? -this.sort.dir : 1 };
    this.showSort();
    this.render();
  }

  showSort() {
    for (const [key, th] of this.headers) {
      if (key === this.sort.key) th.setAttribute("aria-sort", this.sort.dir > 0 ? "ascending" : "descending");
      else th.removeAttribute("aria-sort");
    }
  }

  row(v) {
    let r = this.rows.get(v.sysid);
    if (r) return r;
    const tr = document.createElement("tr");
    tr.dataset.sysid = String(v.sysid);
    tr.tabIndex = this.rows.size === 0 ? 0 : -1;  // one row in the tab order; the arrow keys reach the others
    tr.setAttribute("aria-selected", "false");
    const cells = {};
    for (const col of COLUMNS) {
      const td = document.createElement("td");
      td.dataset.field = col.key;
      cells[col.key] = td;
      tr.append(td);
    }
    this.body.append(tr);
    r = { tr, cells, text: {}, view: v, lost: false };
    this.rows.set(v.sysid, r);
    return r;
  }

  // write every vehicle's cells where their text changed; re-sort once SORT_PERIOD has passed since the last sort
  update(views) {
    for (const v of views) {
      const r = this.row(v);
      r.view = v;
      for (const col of COLUMNS) {
        const text = col.text(v);
        if (r.text[col.key] !== text) { r.text[col.key] = text; r.cells[col.key].textContent = text; }
        const title = col.title && col.title(v);
        if (title && r.cells[col.key].title !== title) r.cells[col.key].title = title;
        const tone = col.tone ? col.tone(v) : "";
        if ((r.cells[col.key].dataset.tone || "") !== tone) r.cells[col.key].dataset.tone = tone;
      }
      if (r.lost !== v.lost) { r.lost = v.lost; r.tr.classList.toggle("lost", v.lost); }
    }
    if (performance.now() - this.lastSort >= SORT_PERIOD) this.render();
  }

  // order the rows by the sort column and hide those the filter leaves out; the DOM moves only if the order changed
  render() {
    this.lastSort = performance.now();
    const col = COLUMNS.find((c) => c.key === this.sort.key);
    const rows = [...this.rows.values()];
    rows.sort((a, b) => compare(col.value(a.view), col.value(b.view)) * this.sort.dir || a.view.sysid - b.view.sysid);
    const current = [...this.body.rows];
    if (rows.some((r, k) => current[k] !== r.tr)) this.body.append(...rows.map((r) => r.tr));
    const terms = this.filter.value.toLowerCase().split(/\s+/).filter(Boolean);
    for (const r of rows) {
      const fields = FILTERED.map((k) => r.text[k].toLowerCase());
      const hide = !terms.every((term) => fields.some((f) => f.includes(term)));
      if (r.tr.hidden !== hide) r.tr.hidden = hide;
    }
  }

  shown() {
    return [...this.rows.values()].filter((r) => !r.tr.hidden).length;
  }

  select(sysid) {
    this.selected = sysid;
    for (const [id, r] of this.rows) {
      const on = id === sysid;
      r.tr.setAttribute("aria-selected", String(on));
      r.tr.classList.toggle("selected", on);
      if (on) this.focusable(r.tr);
    }
    this.onSelect(sysid);
  }

  focusable(tr) {
    for (const r of this.rows.values()) r.tr.tabIndex = r.tr === tr ? 0 : -1;
  }

  key(ev) {
    const tr = ev.target.closest("tr");
    if (!tr) return;
    const visible = [...this.body.rows].filter((r) => !r.hidden);
    const k = visible.indexOf(tr);
    const to = { ArrowDown: k + 1, ArrowUp: k - 1, Home: 0, End: visible.length - 1 }[ev.key];
    if (to !== undefined) {
      ev.preventDefault();
      const next = visible[Math.max(0, Math.min(visible.length - 1, to))];
      if (next) { this.focusable(next); next.focus(); }
    } else if (ev.key === "Enter" || ev.key === " ") {
      ev.preventDefault();
      this.select(Number(tr.dataset.sysid));
    }
  }
}
