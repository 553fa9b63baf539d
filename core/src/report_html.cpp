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
const fmt = (v, unit) => unit === "%" ? (v * 100).toFixed(1) + "%" : unit === "MB" ? (v / 1e6).toFixed(2) + " MB"
  : unit === "ms" ? (v / 1e6).toFixed(3) + " ms" : (+v).toFixed(1);
function chart(title, lines, unit) {
  const card = document.createElement("div"); card.className = "card";
  card.innerHTML = "<b>" + title + "</b>"; document.getElementById("charts").appendChild(card);
  const W = 440, H = 200, L = 60, B = 24, T = 8;
  const svg = el("svg", {width: W, height: H, viewBox: `0 0 ${W} ${H}`}, card);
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
    legend.innerHTML += `<span><i class="sw" style="background:${c}"></i>${l.name}</span>`;
  });
}
function drawGraph() {
  const g = R.graph, level = {}, byId = {};
  g.nodes.forEach(n => { level[n.id] = 0; byId[n.id] = n; });
  for (let pass = 0; pass < g.nodes.length; pass++)
    for (const e of g.edges) if (!e.back_edge) level[e.to] = Math.max(level[e.to], level[e.from] + 1);
  const cols = {}; g.nodes.forEach(n => (cols[level[n.id]] = cols[level[n.id]] || []).push(n.id));
  const pos = {}, BW = 130, BH = 38, GX = 50, GY = 18;
  let rows = 0;
  for (const c in cols) { cols[c].forEach((id, r) => pos[id] = [20 + c * (BW + GX), 20 + r * (BH + GY)]); rows = Math.max(rows, cols[c].length); }
  const W = 40 + Object.keys(cols).length * (BW + GX), H = 70 + rows * (BH + GY);
  const svg = el("svg", {width: W, height: H}, document.getElementById("graph"));
  const seen = {};
  for (const e of g.edges) {
    const [x1, y1] = pos[e.from], [x2, y2] = pos[e.to], key = e.from + ">" + e.to, k = seen[key] = (seen[key] || 0) + 1;
    let d, lx, ly;
    if (e.back_edge) {  // a loop: curve under the boxes, from the consumer back to the producer
      const y = Math.max(y1, y2) + BH + 14 + 10 * k;
      d = `M${x1 + BW / 2},${y1 + BH} C${x1 + BW / 2},${y} ${x2 + BW / 2},${y} ${x2 + BW / 2},${y2 + BH}`;
      lx = (x1 + x2 + BW) / 2; ly = y - 2;
    } else {
      const off = (k - 1) * 8;
      d = `M${x1 + BW},${y1 + BH / 2 + off} L${x2},${y2 + BH / 2 + off}`;
      lx = (x1 + BW + x2) / 2; ly = (y1 + y2 + BH) / 2 - 3 + off * 2;
    }
    el("path", {d, fill: "none", stroke: e.back_edge ? "#d62728" : "#555", "stroke-dasharray": e.back_edge ? "4 3" : ""}, svg);
    const t = el("text", {x: lx, y: ly, "font-size": 9, "text-anchor": "middle"}, svg);
    t.textContent = e.from_port + "→" + e.to_port;
  }
  for (const n of g.nodes) {
    const [x, y] = pos[n.id];
    el("rect", {x, y, width: BW, height: BH, rx: 6, fill: "#eef4fb", stroke: "#1f77b4"}, svg);
    const a = el("text", {x: x + 6, y: y + 15, "font-size": 12, "font-weight": "bold"}, svg); a.textContent = n.id;
    const b = el("text", {x: x + 6, y: y + 30, "font-size": 10}, svg); b.textContent = n.type;
  }
}
function main() {
  const p = R.process, ids = Object.keys(R.nodes);
  document.getElementById("title").textContent = "Kestrel run: " + R.graph.name;
  document.getElementById("summary").innerHTML =
    `${R.graph.file} · executor ${R.graph.executor} · wall ${p.wall_s.toFixed(2)} s · fps ${p.achieved_fps.toFixed(1)}` +
    (p.target_fps > 0 ? ` of ${p.target_fps}` : "") + ` · CPU ${(p.cpu_share * 100).toFixed(1)}% of a core · peak RSS ${(p.peak_rss_bytes / 1e6).toFixed(1)} MB` +
    (p.ok ? "" : ` · <span class="err">failed: ${p.error}</span>`);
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
  let h = "<table><tr><th>node</th><th>type</th><th>calls</th><th>out</th><th>dropped</th><th>errors</th><th>p50 µs</th><th>p99 µs</th>" +
    "<th>CPU %</th><th>alloc MB</th><th>peak live MB</th><th>allocs/packet</th><th>latency p50 ms</th><th>metrics</th></tr>";
  for (const id of ids) {
    const n = R.nodes[id];
    h += `<tr><td>${id}</td><td>${n.type}</td><td>${n.calls}</td><td>${n.packets_out}</td><td>${n.dropped}</td><td>${n.errors}</td>` +
      `<td>${(n.wall_ns.p50 / 1e3).toFixed(1)}</td><td>${(n.wall_ns.p99 / 1e3).toFixed(1)}</td><td>${(n.cpu_share * 100).toFixed(1)}</td>` +
      `<td>${(n.alloc_bytes / 1e6).toFixed(2)}</td><td>${(n.peak_live_bytes / 1e6).toFixed(2)}</td><td>${n.allocs_per_packet.toFixed(2)}</td>` +
      `<td>${(n.latency_ns.p50 / 1e6).toFixed(3)}</td><td>${Object.keys(n.metrics).map(k => k + "=" + JSON.stringify(n.metrics[k])).join(", ")}</td></tr>`;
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
