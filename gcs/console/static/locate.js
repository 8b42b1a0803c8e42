// Find the line of a field path ("formation.vehicles.0.sysid") in a YAML or JSON document, to show the
// server's validation error next to the field. Block and flow YAML and pretty or one-line JSON; a key that
// is not in the document is skipped; when an item cannot be found, the line of the deepest part that was.
export function locate(text, loc) {
  const lines = text.split("\n");
  if (!loc) return 0;
  const parts = loc.split(".");
  let line = 0;       // where the search for the next part starts
  let indent = -1;    // indentation of the container found so far
  let found = 0;
  for (const part of parts) {
    const hit = /^\d+$/.test(part) ? findItem(lines, line, indent, Number(part)) : findKey(lines, line, indent, part);
    if (hit === null) {
      if (/^\d+$/.test(part)) break;
      continue;  // a part not in the document (pydantic's union tag, as in obstacles.2.cylinder.radius): skip it
    }
    if (hit.inline) return hit.line;  // inside a flow mapping or a one-line document: that line
    [line, indent, found] = [hit.line, hit.indent, hit.line];
  }
  return found;
}

const ind = (s) => s.length - s.trimStart().length;
const isBlank = (s) => !s.trim() || s.trimStart().startsWith("#");

function end(lines, from, indent) {
  // first line after `from` at or above `indent` (the end of the container opened at `from`)
  for (let k = from + 1; k < lines.length; k++) if (!isBlank(lines[k]) && ind(lines[k]) <= indent) return k;
  return lines.length;
}

function findKey(lines, from, indent, key) {
  const re = new RegExp(`^\\s*(-\\s+)?["']?${key.replace(/[.*+?^${}()|[\]\\]/g, "\\$&")}["']?\\s*:`);
  const inline = new RegExp(`[{,]\\s*["']?${key}["']?\\s*:`);
  const stop = indent < 0 ? lines.length : end(lines, from, indent);
  if (indent >= 0 && inline.test(lines[from])) return { line: from, indent, inline: true };
  for (let k = indent < 0 ? from : from + 1; k < stop; k++) {
    if (re.test(lines[k])) return { line: k, indent: ind(lines[k]) + (lines[k].trimStart().startsWith("-") ? 2 : 0) };
    if (inline.test(lines[k])) return { line: k, indent: ind(lines[k]), inline: true };
  }
  return null;
}

function findItem(lines, from, indent, n) {
  const stop = end(lines, from, indent);
  if (/\[\s*[^\s\]]/.test(lines[from].split(":").slice(1).join(":"))) return { line: from, indent, inline: true };
  let count = -1;
  let itemIndent = null;
  for (let k = from + 1; k < stop; k++) {
    const s = lines[k];
    if (isBlank(s)) continue;
    const t = s.trimStart();
    if (t.startsWith("-") && (itemIndent === null || ind(s) === itemIndent)) {
      itemIndent = ind(s);
      if (++count === n) {
        const flow = /^-\s*[{[]/.test(t);
        return { line: k, indent: ind(s), inline: flow };
      }
    } else if (t.startsWith("{") || t.startsWith("[")) {  // pretty JSON: one item per opening bracket
      if (itemIndent === null) itemIndent = ind(s);
      if (ind(s) === itemIndent && ++count === n) return { line: k, indent: ind(s) };
    } else if (itemIndent === null && /^["\d-]/.test(t)) {  // JSON scalars, one per line
      if (++count === n) return { line: k, indent: ind(s), inline: true };
    }
  }
  return null;
}
