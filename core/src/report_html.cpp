// The HTML run report: one self-contained page, the report JSON embedded and drawn as SVG
// by a small inline script (no network, no external script, so it opens on a ground station
// without internet).
#include "kestrel/report.hpp"

namespace kestrel {

namespace {

const char* kPage = R"HTML(<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Kestrel run report</title>
<style>
body{font:14px/1.4 system-ui,sans-serif;margin:24px;color:#222;background:#fafafa}
h1{font-size:20px;margin:0 0 4px} h2{font-size:16px;margin:24px 0 8px}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(460px,1fr));gap:16px}
.card{background:#fff;border:1px solid #ddd;border-radius:6px;padding:8px 12px}
table{border-collapse:collapse;background:#fff} td,th{border:1px solid #ddd;padding:3px 8px;text-align:right}
th{background:#f0f0f0} td:first-child,td:nth-child(2){text-align:left}
.legend span{display:inline-block;margin-right:10px;font-size:12px} .sw{width:10px;height:10px;display:inline-block;margin-right:3px}
.err{color:#b00}
</style></head><body>
<h1 id="title"></h1><div id="summary"></div>
<h2>Graph</h2><div class="card" id="graph"></div>
<h2>Over time</h2><div class="grid" id="charts"></div>
<h2>Nodes</h2><div id="table"></div>
<script id="report" type="application/json">@REPORT@</script>
<script>
"use strict";
const R = JSON.parse(document.getElementById("report").textContent);
const colors = ["#1f77b4","#ff7f0e","#2ca02c","#d62728","#9467bd","#8c564b","#e377c2","#7f7f7f","#bcbd22","#17becf"];
const el = (tag, attrs, parent) => { const e = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]); if (parent) parent.appendChild(e); return e; };
const esc = v => String(v).replace(/[&<>"]/g, c => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"})[c]);
const fmt = (v, unit) => unit === "%" ? (v * 100).toFixed(1) + "%" : unit === "MB" ? (v / 1e6).toFixed(2) + " MB"
  : unit === "ms" ? (v / 1e6).toFixed(3) + " ms" : Math.abs(v) < 10 ? String(+(+v).toPrecision(3)) : (+v).toFixed(1);
function chart(title, lines, unit) {
  const card = document.createElement("div"); card.className = "card";
  card.innerHTML = "<b>" + title + "</b>"; document.getElementById("charts").appendChild(card);
  const W = 440, H = 200, L = 60, B = 24, T = 8;
  const svg = el("svg", {width: W, height: H, viewBox: `0 0 ${W} ${H}`, style: "display:block"}, card);
  let xmax = 0, ymax = 0;
  for (const l of lines) for (const [x, y] of l.points) { xmax = Math.max(xmax, x); ymax = Math.max(ymax, y); }
  if (xmax <= 0) xmax = 1; if (ymax <= 0) ymax = 1;
  const sx = x => L + (W - L - 8) * x / xmax, sy = y => H - B - (H - B - T) * y / ymax;
  el("line", {x1: L, y1: H - B, x2: W - 8, y2: H - B, stroke: "#888"}, svg);
  el("line", {x1: L, y1: T, x2: L, y2: H - B, stroke: "#888"}, svg);
  for (let i = 0; i <= 4; i++) {
    const y = ymax * i / 4, t = el("text", {x: L - 4, y: sy(y) + 4, "text-anchor": "end", "font-size": 10}, svg);
    t.textContent = fmt(y, unit);
    el("line", {x1: L, y1: sy(y), x2: W - 8, y2: sy(y), stroke: "#eee"}, svg);
  }
  const xl = el("text", {x: W - 8, y: H - 6, "text-anchor": "end", "font-size": 10}, svg); xl.textContent = xmax.toFixed(1) + " s";
  const legend = document.createElement("div"); legend.className = "legend"; card.appendChild(legend);
  lines.forEach((l, i) => {
    const c = colors[i % colors.length];
    el("polyline", {fill: "none", stroke: c, "stroke-width": 1.5,
      points: l.points.map(([x, y]) => sx(x).toFixed(1) + "," + sy(y).toFixed(1)).join(" ")}, svg);
    // Few points (a metric set once, in stop()) would draw no line: mark each.
    if (l.points.length <= 40) for (const [x, y] of l.points) el("circle", {cx: sx(x), cy: sy(y), r: 2.5, fill: c}, svg);
    legend.innerHTML += `<span><i class="sw" style="background:${c}"></i>${esc(l.name)}</span>`;
  });
}
// The graph, one column per level (longest path from a source), laid out to fit the panel:
// columns wrap into bands below each other when they would not fit, gaps are as wide as the
// longest edge label, every label sits in the gap beside its source, where no box is, and
// the drawing scales down (viewBox) rather than overflow.
function drawGraph() {
  const g = R.graph, level = {}, panel = document.getElementById("graph");
  g.nodes.forEach(n => { level[n.id] = 0; });
  for (let pass = 0; pass < g.nodes.length; pass++)
    for (const e of g.edges) if (!e.back_edge) level[e.to] = Math.max(level[e.to], level[e.from] + 1);
  const svg = el("svg", {}, panel);
  const measure = (text, size, bold) => {
    const t = el("text", {"font-size": size, "font-weight": bold ? "bold" : "normal"}, svg);
    t.textContent = text; const w = t.getComputedTextLength(); svg.removeChild(t); return w;
  };
  const label = e => e.from_port + "→" + e.to_port;
  let BW = 130, GX = 50;
  for (const n of g.nodes) BW = Math.max(BW, measure(n.id, 12, true) + 14, measure(n.type, 10) + 14);
  for (const e of g.edges) GX = Math.max(GX, measure(label(e), 9) + 24);
  const BH = 38, GY = 18, M = GX / 2 + 8, pitch = BW + GX, BAND_GAP = 44;
  const levels = Math.max(0, ...Object.values(level)) + 1;
  // One band if it fits; else as many columns as fit with a whole gap after the last one,
  // where the edges to the next band turn down.
  const room = panel.clientWidth - 24, oneBand = 2 * M + levels * pitch - GX <= room;
  const perBand = oneBand ? levels : Math.max(1, Math.min(levels, Math.floor((room - M) / pitch)));
  const bands = Math.ceil(levels / perBand), rowsIn = new Array(bands).fill(0), pos = {}, cell = {};
  for (const n of g.nodes) {
    const b = Math.floor(level[n.id] / perBand), c = level[n.id] % perBand, k = (b + "," + c);
    cell[k] = (cell[k] || 0) + 1; rowsIn[b] = Math.max(rowsIn[b], cell[k]);
    pos[n.id] = {b, c, r: cell[k] - 1};
  }
  const top = [20];
  for (let b = 1; b < bands; b++) top.push(top[b - 1] + rowsIn[b - 1] * (BH + GY) + BAND_GAP);
  for (const id in pos) { const p = pos[id]; p.x = M + p.c * pitch; p.y = top[p.b] + p.r * (BH + GY); }
  const backs = g.edges.filter(e => e.back_edge).length;
  const W = bands > 1 ? M + perBand * pitch : 2 * M + perBand * pitch - GX, H = top[bands - 1] + rowsIn[bands - 1] * (BH + GY) + 20 + 12 * backs;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`); svg.setAttribute("width", W);
  svg.setAttribute("style", "max-width:100%;height:auto");
  // Each edge leaves its source and reaches its target at a height of its own, so that two
  // edges into one node do not merge.
  const outs = {}, ins = {}, slot = (m, id, e) => (m[id] = m[id] || []).push(e);
  for (const e of g.edges) if (!e.back_edge) { slot(outs, e.from, e); slot(ins, e.to, e); }
  const at = (m, id, e, y) => y + BH * (m[id].indexOf(e) + 1) / (m[id].length + 1);
  const crossing = {};  // edges to a later band, per gap between bands: spread over its height
  for (const e of g.edges) if (!e.back_edge && pos[e.from].b !== pos[e.to].b) slot(crossing, pos[e.from].b, e);
  const seen = {}, labels = [];
  for (const e of g.edges) {
    const a = pos[e.from], z = pos[e.to], key = e.from + ">" + e.to, k = seen[key] = (seen[key] || 0) + 1;
    const y1 = e.back_edge ? 0 : at(outs, e.from, e, a.y), y2 = e.back_edge ? 0 : at(ins, e.to, e, z.y);
    let d, lx, ly;
    if (e.back_edge) {  // a loop: curve under the boxes, from the consumer back to the producer
      const y = Math.max(a.y, z.y) + BH + 14 + 10 * k;
      d = `M${a.x + BW / 2},${a.y + BH} C${a.x + BW / 2},${y} ${z.x + BW / 2},${y} ${z.x + BW / 2},${z.y + BH}`;
      lx = (a.x + z.x + BW) / 2; ly = y - 2;
    } else if (a.b === z.b && z.c === a.c + 1) {  // the next column: straight
      d = `M${a.x + BW},${y1} L${z.x},${y2}`;
      lx = a.x + BW + GX / 2; ly = (y1 + y2) / 2 - 3;
    } else if (a.b === z.b) {  // over columns between: up, along above the boxes, down
      const cy = Math.min(a.y, z.y) - 6 - 4 * (k - 1);
      d = `M${a.x + BW},${y1} L${a.x + BW + GX / 2},${cy} H${z.x - GX / 2} L${z.x},${y2}`;
      lx = a.x + BW + GX / 2; ly = (y1 + cy) / 2;
    } else {  // to a later band: out right, down between the bands, along, down into the target
      const gx1 = a.x + BW + GX / 2, gx2 = z.x - GX / 2, list = crossing[a.b];
      const gy = top[a.b + 1] - BAND_GAP + BAND_GAP * (list.indexOf(e) + 1) / (list.length + 1);
      d = `M${a.x + BW},${y1} H${gx1} V${gy} H${gx2} V${y2} H${z.x}`;
      lx = gx1; ly = y1 - 3;
    }
    el("path", {d, fill: "none", stroke: e.back_edge ? "#d62728" : "#555", "stroke-dasharray": e.back_edge ? "4 3" : ""}, svg);
    labels.push([lx, ly, label(e)]);
  }
  for (const n of g.nodes) {
    const {x, y} = pos[n.id];
    el("rect", {x, y, width: BW, height: BH, rx: 6, fill: "#eef4fb", stroke: "#1f77b4", "data-node": n.id}, svg);
    const a = el("text", {x: x + 6, y: y + 15, "font-size": 12, "font-weight": "bold"}, svg); a.textContent = n.id;
    const b = el("text", {x: x + 6, y: y + 30, "font-size": 10}, svg); b.textContent = n.type;
  }
  // Labels in one gap that would overlap are stacked downwards (a gap is wider than any label,
  // so a label in it never reaches a box).
  const placed = [];
  labels.sort((p, q) => p[1] - q[1]);
  for (const l of labels) {
    const w = measure(l[2], 9) / 2;
    for (let moved = true; moved;) {
      moved = false;
      for (const [x, y, hw] of placed)
        if (Math.abs(x - l[0]) < w + hw + 2 && Math.abs(y - l[1]) < 10) { l[1] = y + 10; moved = true; }
    }
    placed.push([l[0], l[1], w]);
  }
  for (const [x, y, text] of labels) {  // last, over the lines, on a halo
    const t = el("text", {x, y, "font-size": 9, "text-anchor": "middle", class: "edge-label",
      stroke: "#fff", "stroke-width": 3, "paint-order": "stroke"}, svg);
    t.textContent = text;
  }
}
function main() {
  const p = R.process, ids = Object.keys(R.nodes);
  document.getElementById("title").textContent = "Kestrel run: " + R.graph.name;
  const ph = p.phases, phase = k => `${k} ${ph[k].wall_s.toFixed(2)} s (CPU ${ph[k].cpu_s.toFixed(2)} s)`;
  document.getElementById("summary").innerHTML =
    `${esc(R.graph.file)} · executor ${R.graph.executor} · process wall ${p.wall_s.toFixed(2)} s, CPU ${p.cpu_s.toFixed(2)} s` +
    ` (${(p.cpu_share * 100).toFixed(1)}% of a core) · fps ${p.achieved_fps.toFixed(1)}` +
    (p.target_fps > 0 ? ` of ${p.target_fps}` : "") + ` · peak RSS ${(p.peak_rss_bytes / 1e6).toFixed(1)} MB` +
    (ph ? ` · ${phase("start")}, ${phase("run")}, ${phase("stop")}` : "") +
    (p.ok ? "" : ` · <span class="err">failed: ${esc(p.error)}</span>`);
  drawGraph();
  const S = R.series, pts = f => S.map(s => [s.t_s, f(s)]);
  chart("CPU share per node (of one core)", ids.map(id => ({name: id, points: pts(s => s.nodes[id] ? s.nodes[id].cpu_share : 0)})), "%");
  const cores = S.length ? S[0].core_busy.length : 0;
  chart("CPU busy per core (whole machine) and process total",
    [...Array(cores).keys()].map(c => ({name: "core " + c, points: pts(s => s.core_busy[c] || 0)}))
      .concat([{name: "process", points: pts(s => s.cpu_share)}]), "%");
  chart("Memory: live bytes per node and RSS", ids.map(id => ({name: id, points: pts(s => s.nodes[id] ? s.nodes[id].live_bytes : 0)}))
    .concat([{name: "RSS", points: pts(s => s.rss_bytes)}]), "MB");
  chart("Frames per second", [{name: "fps", points: pts(s => s.fps)}], "");
  chart("Latency from capture, p50 per node", ids.map(id => ({name: id, points: pts(s => s.nodes[id] ? s.nodes[id].latency_p50_ns : 0)})), "ms");
  chart("Latency from capture, p99 per node", ids.map(id => ({name: id, points: pts(s => s.nodes[id] ? s.nodes[id].latency_p99_ns : 0)})), "ms");
  // Node metrics over time (Context::metric), one chart per metric name, a line per node; a
  // sample where the node had not published it yet has no point.
  const metricNames = {};
  for (const s of S) for (const id in s.nodes) for (const [k, v] of Object.entries(s.nodes[id].metrics || {}))
    if (typeof v === "number") (metricNames[k] = metricNames[k] || new Set()).add(id);
  for (const k of Object.keys(metricNames).sort())
    chart("Metric " + esc(k), [...metricNames[k]].map(id => ({name: id, points: S.filter(s => s.nodes[id] &&
      typeof (s.nodes[id].metrics || {})[k] === "number").map(s => [s.t_s, s.nodes[id].metrics[k]])})), "");
  let h = "<table><tr><th>node</th><th>type</th><th>calls</th><th>out</th><th>dropped</th><th>errors</th><th>p50 µs</th><th>p99 µs</th>" +
    "<th>CPU %</th><th>start ms</th><th>stop ms</th><th>alloc MB</th><th>peak live MB</th><th>allocs/packet</th><th>latency p50 ms</th><th>metrics</th></tr>";
  const ms = l => l ? `${(l.wall_s * 1e3).toFixed(1)}` : "";
  for (const id of ids) {
    const n = R.nodes[id];
    h += `<tr><td>${id}</td><td>${n.type}</td><td>${n.calls}</td><td>${n.packets_out}</td><td>${n.dropped}</td><td>${n.errors}</td>` +
      `<td>${(n.wall_ns.p50 / 1e3).toFixed(1)}</td><td>${(n.wall_ns.p99 / 1e3).toFixed(1)}</td><td>${(n.cpu_share * 100).toFixed(1)}</td>` +
      `<td>${ms(n.start)}</td><td>${ms(n.stop)}</td>` +
      `<td>${(n.alloc_bytes / 1e6).toFixed(2)}</td><td>${(n.peak_live_bytes / 1e6).toFixed(2)}</td><td>${n.allocs_per_packet.toFixed(2)}</td>` +
      `<td>${(n.latency_ns.p50 / 1e6).toFixed(3)}</td><td>${esc(Object.keys(n.metrics).map(k => k + "=" + JSON.stringify(n.metrics[k])).join(", "))}</td></tr>`;
  }
  document.getElementById("table").innerHTML = h + "</table>";
}
main();
</script></body></html>
)HTML";

}  // namespace

std::string report_html(const nlohmann::json& report) {
  std::string page = kPage;
  // Inside <script>, "</" would end the element: escape it in the embedded JSON.
  std::string data = report.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  std::string safe;
  safe.reserve(data.size());
  for (std::size_t i = 0; i < data.size(); ++i) {
    if (data[i] == '<' && i + 1 < data.size() && data[i + 1] == '/') {
      safe += "<\\/";
      ++i;
    } else {
      safe += data[i];
    }
  }
  page.replace(page.find("@REPORT@"), 8, safe);
  return page;
}

}  // namespace kestrel
