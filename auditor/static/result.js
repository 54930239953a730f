/* The result view of one audited log: headline, sensor table, findings, parameter changes,
 * downloads and per-sensor plots. Used unchanged by the web page (auditor/web) and by the
 * self-contained HTML report (auditor/report/html.py).
 *
 * Input: {report: <the `check --json` object>, series: <auditor.report.series.plot_series>,
 *         params: {filename, text} | null, links: {json, html, rrd, params, timeline} | null,
 *         filename}.
 * Every string from a log reaches the DOM through textContent / attributes, never innerHTML.
 */
(function () {
  "use strict";

  var SENSOR_NAMES = {
    gnss_pos: "GNSS position", gnss_vel: "GNSS velocity", gnss_hgt: "GNSS height", gnss_yaw: "GNSS yaw",
    baro_hgt: "baro height", rng_hgt: "range-finder height", mag: "magnetometer", heading: "heading",
    airspeed: "airspeed", sideslip: "sideslip", optical_flow: "optical flow", ev_pos: "vision position",
    ev_vel: "vision velocity", ev_hgt: "vision height", ev_yaw: "vision yaw", gravity: "gravity",
    drag: "drag", aux_vel: "auxiliary velocity", fake_pos: "fake position", fake_hgt: "fake height",
    hagl: "height above ground"
  };
  var AXIS_COLORS = ["#d63c3c", "#28a03c", "#325ae6", "#c87800", "#963cc8"];

  function el(tag, attrs, children) {
    var node = document.createElement(tag);
    if (attrs) {
      Object.keys(attrs).forEach(function (k) {
        var v = attrs[k];
        if (v === null || v === undefined || v === false) return;
        if (k === "text") node.textContent = String(v);
        else if (k === "cls") node.className = v;
        else node.setAttribute(k, String(v));
      });
    }
    (children || []).forEach(function (c) {
      if (c === null || c === undefined) return;
      node.appendChild(typeof c === "string" ? document.createTextNode(c) : c);
    });
    return node;
  }

  function fmt(v, digits) {
    if (v === null || v === undefined || typeof v !== "number" || !isFinite(v)) return "";
    var d = digits || 3;
    var a = Math.abs(v);
    if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(d - 1);
    return String(Number(v.toPrecision(d)));
  }

  function sensorName(s) { return SENSOR_NAMES[s] || s; }
  function fmtT(t) { return fmt(t, 4) + " s"; }

  /* One sentence per inconsistent stream: verdict, factor, when; and its rejected fixes. */
  function headline(report) {
    var lines = [];
    var findings = report.findings || [];
    (report.sensors || []).forEach(function (s) {
      if (s.verdict !== "overconfident" && s.verdict !== "underconfident") return;
      var text = "EKF " + s.instance + " " + sensorName(s.sensor) + " " + s.verdict;
      if (typeof s.effect === "number" && s.effect > 0) {
        text += s.verdict === "overconfident" ? ": S too small by " + fmt(s.effect, 2) + "x"
                                              : ": S too large by " + fmt(1 / s.effect, 2) + "x";
      }
      var nisF = findings.filter(function (f) {
        return f.sensor === s.sensor && f.instance === s.instance && /^nis-/.test(f.name || "") &&
          f.t_start !== null && f.t_end !== null;
      })[0];
      if (nisF) text += " from " + fmt(nisF.t_start, 4) + " s to " + fmt(nisF.t_end, 4) + " s";
      var rej = (s.rejected && s.rejected.count) || 0;
      if (rej) {
        var rf = findings.filter(function (f) {
          return f.sensor === s.sensor && f.instance === s.instance && f.name === "rejected-fixes";
        })[0];
        text += "; " + rej + " fixes rejected";
        if (rf && rf.t_start !== null) text += " from " + fmt(rf.t_start, 4) + " s";
      }
      lines.push(text);
    });
    return lines;
  }

  function statusLine(report) {
    if (report.status === "error") return "could not be audited";
    var n = (report.sensors || []).length;
    var bad = (report.sensors || []).filter(function (s) {
      return s.verdict === "overconfident" || s.verdict === "underconfident";
    }).length;
    var ne = (report.sensors || []).filter(function (s) { return s.verdict === "not_evaluated"; }).length;
    if (bad) return bad + " of " + n + " streams inconsistent";
    return "every evaluated stream consistent (" + (n - ne) + " evaluated, " + ne + " not evaluated)";
  }

  function renderHeader(root, data) {
    var r = data.report, log = r.log || {};
    var name = data.filename || (log.path || "").split(/[\\/]/).pop();
    var meta = [log.autopilot, log.firmware, log.vehicle, log.estimator].filter(Boolean).join(" · ");
    if (typeof log.duration_s === "number") meta += (meta ? " · " : "") + fmt(log.duration_s, 4) + " s";
    root.appendChild(el("header", {cls: "ekf-head"}, [
      el("h1", {text: name, cls: "ekf-filename"}),
      el("p", {cls: "ekf-meta", text: meta}),
      el("p", {cls: "ekf-status"}, [
        el("span", {cls: "ekf-badge status-" + r.status, "data-status": r.status, text: r.status}),
        " " + statusLine(r)
      ])
    ]));
    if (r.status === "error") {
      root.appendChild(el("p", {cls: "ekf-error", role: "alert", text: r.error || "unreadable log"}));
      return;
    }
    var lines = headline(r);
    if (lines.length) {
      root.appendChild(el("ul", {cls: "ekf-headline"}, lines.map(function (t) { return el("li", {text: t}); })));
    }
  }

  function renderTable(root, report) {
    var head = ["EKF", "sensor", "verdict", "effect (S off by)", "NIS mean", "band", "windows high / low / all",
                "rejected", "diagnoses", "not evaluated because"];
    var rows = (report.sensors || []).map(function (s) {
      var band = s.nis_band ? fmt(s.nis_band[0]) + "–" + fmt(s.nis_band[1]) : "";
      var win = s.windows ? s.windows_high + " / " + s.windows_low + " / " + s.windows : "";
      var rej = s.rejected && s.rejected.count ? s.rejected.count + " (" + fmt(100 * s.rejected.fraction, 2) + " %)" : "0";
      var tr = el("tr", {"data-instance": s.instance, "data-sensor": s.sensor, "data-verdict": s.verdict}, [
        el("td", {text: s.instance + (s.primary ? " (primary)" : "")}),
        el("td", {text: s.sensor, title: sensorName(s.sensor)}),
        el("td", {cls: "verdict verdict-" + s.verdict, text: s.verdict}),
        el("td", {text: fmt(s.effect)}),
        el("td", {text: fmt(s.nis_mean)}),
        el("td", {text: band}),
        el("td", {text: win}),
        el("td", {text: rej}),
        el("td", {text: (s.diagnoses || []).join(", ")}),
        el("td", {cls: "reason", text: s.reason || ""})
      ]);
      return tr;
    });
    root.appendChild(el("section", {cls: "ekf-section"}, [
      el("h2", {text: "Sensors per EKF instance"}),
      el("div", {cls: "ekf-scroll"}, [el("table", {cls: "ekf-table"}, [
        el("thead", null, [el("tr", null, head.map(function (h) { return el("th", {text: h}); }))]),
        el("tbody", null, rows)
      ])])
    ]));
  }

  function renderFindings(root, report) {
    var fs = report.findings || [];
    var items = fs.map(function (f) {
      var where = f.sensor ? " EKF " + f.instance + " " + f.sensor : "";
      var li = el("li", {cls: "finding finding-" + f.severity, "data-code": f.code}, [
        el("span", {cls: "ekf-badge sev-" + f.severity, text: f.severity}),
        el("code", {text: f.code}), el("span", {cls: "where", text: where}),
        el("div", {cls: "message", text: f.message})
      ]);
      if (f.fix && f.fix.param) {
        var change = f.fix.param + (f.fix.current !== null && f.fix.current !== undefined ? " " + fmt(f.fix.current, 4) : "") +
          (f.fix.suggested !== null && f.fix.suggested !== undefined ? " → " + fmt(f.fix.suggested, 4) : "");
        li.appendChild(el("div", {cls: "fix"}, [el("strong", {text: "fix: "}), el("code", {text: change}),
                                                  " " + (f.fix.why || "")]));
      }
      return li;
    });
    root.appendChild(el("section", {cls: "ekf-section"}, [
      el("h2", {text: "Findings (" + fs.length + ")"}),
      fs.length ? el("ul", {cls: "ekf-findings"}, items) : el("p", {text: "No findings."})
    ]));
    if ((report.warnings || []).length) {
      root.appendChild(el("section", {cls: "ekf-section"}, [
        el("h2", {text: "Parser notes"}),
        el("ul", null, report.warnings.map(function (w) { return el("li", {text: w}); }))
      ]));
    }
  }

  function download(name, text, mime) {
    var blob = new Blob([text], {type: mime || "text/plain"});
    var a = el("a", {href: URL.createObjectURL(blob), download: name});
    document.body.appendChild(a); a.click(); a.remove();
  }

  function renderParams(root, data) {
    var recs = data.report.recommendations || [];
    var sec = el("section", {cls: "ekf-section ekf-params"}, [el("h2", {text: "Parameter changes"})]);
    if (!recs.length) {
      sec.appendChild(el("p", {text: "No parameter change is suggested."}));
      root.appendChild(sec);
      return;
    }
    sec.appendChild(el("table", {cls: "ekf-table"}, [
      el("thead", null, [el("tr", null, ["parameter", "in the log", "suggested", "why"].map(function (h) {
        return el("th", {text: h});
      }))]),
      el("tbody", null, recs.map(function (r) {
        return el("tr", {"data-param": r.param}, [el("td", null, [el("code", {text: r.param})]),
          el("td", {text: fmt(r.current, 4)}), el("td", {text: fmt(r.suggested, 4)}), el("td", {text: r.why})]);
      }))
    ]));
    if (data.params) {
      var pre = el("pre", {cls: "ekf-paramfile", text: data.params.text});
      var copy = el("button", {type: "button", text: "Copy"});
      copy.addEventListener("click", function () {
        if (navigator.clipboard) navigator.clipboard.writeText(data.params.text).catch(function () {});
      });
      var dl;
      if (data.links && data.links.params) {
        dl = el("a", {href: data.links.params, download: data.params.filename, cls: "button", text: "Download " + data.params.filename});
      } else {
        dl = el("button", {type: "button", text: "Download " + data.params.filename});
        dl.addEventListener("click", function () { download(data.params.filename, data.params.text); });
      }
      sec.appendChild(el("div", {cls: "ekf-actions"}, [copy, dl]));
      sec.appendChild(pre);
    }
    root.appendChild(sec);
  }

  function renderDownloads(root, data) {
    var links = data.links;
    if (!links) return;
    var items = [];
    if (links.json) items.push(el("a", {href: links.json, download: "", cls: "button", text: "JSON report"}));
    if (links.html) items.push(el("a", {href: links.html, download: "", cls: "button", text: "HTML report"}));
    if (links.rrd) items.push(el("a", {href: links.rrd, download: "", cls: "button", text: ".rrd recording"}));
    if (links.timeline) items.push(el("a", {href: links.timeline, target: "_blank", rel: "noopener", cls: "button",
                                           text: "Open timeline"}));
    if (items.length) root.appendChild(el("section", {cls: "ekf-section"}, [el("h2", {text: "Downloads"}),
                                                                         el("div", {cls: "ekf-actions"}, items)]));
  }

  /* --- plots ----------------------------------------------------------------------------- */

  /* Shade the ground phases (complement of in-air) and mark primary-instance changes. */
  function phaseHook(series) {
    return function (u) {
      var ctx = u.ctx, top = u.bbox.top, h = u.bbox.height, left = u.bbox.left, right = left + u.bbox.width;
      var x = function (t) { return Math.min(right, Math.max(left, u.valToPos(t, "x", true))); };
      ctx.save();
      ctx.fillStyle = "rgba(120,120,120,0.13)";
      var air = series.in_air || [], prev = series.t_start;
      air.forEach(function (iv) {
        if (iv[0] > prev) ctx.fillRect(x(prev), top, x(iv[0]) - x(prev), h);
        prev = Math.max(prev, iv[1]);
      });
      if (air.length && series.t_end > prev) ctx.fillRect(x(prev), top, x(series.t_end) - x(prev), h);
      ctx.strokeStyle = "rgba(150,60,200,0.8)";
      ctx.setLineDash([4, 3]);
      (series.primary || []).slice(1).forEach(function (p) {
        var px = u.valToPos(p[0], "x", true);
        if (px < left || px > right) return;
        ctx.beginPath(); ctx.moveTo(px, top); ctx.lineTo(px, top + h); ctx.stroke();
      });
      ctx.restore();
    };
  }

  function line(label, color, extra) {
    var s = {label: label, stroke: color, width: 1.2, points: {show: false}};
    Object.keys(extra || {}).forEach(function (k) { s[k] = extra[k]; });
    return s;
  }
  function marks(label, color) {
    return {label: label, stroke: color, fill: color, paths: function () { return null; },
            points: {show: true, size: 7, stroke: color, fill: color, width: 1}};
  }

  function makePlot(container, title, opts, data, group, series) {
    var box = el("div", {cls: "ekf-plot"}, [el("h4", {text: title})]);
    container.appendChild(box);
    var width = Math.max(320, (container.clientWidth || 900) - 8);
    opts.width = width;
    opts.height = opts.height || 170;
    opts.scales = opts.scales || {};
    opts.scales.x = {time: false};
    opts.axes = [{label: "time [s]", size: 36}, {size: 56}];
    opts.legend = {live: false};
    opts.cursor = {sync: {key: group.key, setSeries: false}, drag: {x: true, y: false}};
    opts.hooks = {drawClear: [phaseHook(series)], setScale: [function (u, key) {
      if (key !== "x" || group.busy) return;
      group.busy = true;
      group.plots.forEach(function (p) {
        if (p !== u) p.setScale("x", {min: u.scales.x.min, max: u.scales.x.max});
      });
      group.busy = false;
    }]};
    var plot = new uPlot(opts, data, box);
    plot.root.addEventListener("dblclick", function () {
      group.plots.forEach(function (p) { p.setScale("x", {min: series.t_start, max: series.t_end}); });
    });
    group.plots.push(plot);
    return plot;
  }

  function innovationPlot(container, s, ax, j, group, series) {
    var t = ax.t, v = ax.innovation, sd = ax.sigma, n = t.length;
    if (!n) return;
    var data = [t, v], ser = [{label: "t"}, line(ax.axis + " innovation [" + s.units + "]", AXIS_COLORS[j % 5], {width: 1.4})];
    if (sd) {
      var p = [], m = [], gp = [], gm = [];
      for (var i = 0; i < n; i++) {
        var q = sd[i];
        p.push(q === null ? null : q); m.push(q === null ? null : -q);
        if (s.gate) { gp.push(q === null ? null : s.gate * q); gm.push(q === null ? null : -s.gate * q); }
      }
      data.push(p, m); ser.push(line("+σ", "#999"), line("−σ", "#999"));
      if (s.gate) { data.push(gp, gm); ser.push(line("+" + s.gate + "σ gate", "#e68c00"), line("−" + s.gate + "σ", "#e68c00")); }
    }
    if (ax.rejected.length) {
      var r = new Array(n).fill(null);
      ax.rejected.forEach(function (i) { r[i] = v[i]; });
      data.push(r); ser.push(marks("rejected", "#dc0000"));
    }
    makePlot(container, "innovation " + ax.axis + " with ±σ" + (s.gate ? " and ±" + s.gate + "σ (gate)" : ""),
             {series: ser}, data, group, series);
  }

  function nisPlot(container, s, group, series) {
    var w = s.nis;
    var t = [], mean = [], lo = [], hi = [], k = [];
    for (var i = 0; i < w.mean.length; i++) {
      t.push(w.t_start[i], w.t_end[i]);
      mean.push(w.mean[i], w.mean[i]); lo.push(w.low[i], w.low[i]); hi.push(w.high[i], w.high[i]);
      k.push(w.dof, w.dof);
    }
    var order = t.map(function (_, i) { return i; }).sort(function (a, b) { return t[a] - t[b]; });
    var pick = function (a) { return order.map(function (i) { return a[i]; }); };
    makePlot(container, "window-mean NIS (" + w.window + " samples, k = " + w.dof + ") against its χ² band: " +
             w.outside + " of " + w.windows + " windows outside",
             {series: [{label: "t"}, line("mean NIS", "#14308f", {width: 2}), line("band low", "#e68c00"),
                       line("band high", "#e68c00"), line("E[NIS] = k", "#666", {dash: [4, 4]})]},
             [pick(t), pick(mean), pick(lo), pick(hi), pick(k)], group, series);
  }

  function ratioPlot(container, s, group, series) {
    var tr = s.test_ratio, n = tr.t.length;
    if (!n) return;
    var data = [tr.t], ser = [{label: "t"}];
    tr.columns.forEach(function (c, j) { data.push(tr.values[j]); ser.push(line("test ratio " + c, AXIS_COLORS[j % 5])); });
    data.push(new Array(n).fill(1)); ser.push(line("gate (ratio = 1)", "#e68c00", {width: 1.5, dash: [6, 3]}));
    if (tr.rejected.length) {
      var r = new Array(n).fill(null);
      tr.rejected.forEach(function (i) {
        var best = null;
        tr.values.forEach(function (col) { if (col[i] !== null && (best === null || col[i] > best)) best = col[i]; });
        r[i] = best === null ? 1 : best;
      });
      data.push(r); ser.push(marks("rejected (" + s.rejected_count + ")", "#dc0000"));
    }
    makePlot(container, "test ratio (squared, gate at 1) and rejected samples", {series: ser}, data, group, series);
  }

  function renderEvents(root, series) {
    var events = (series && series.events) || [];
    if (!events.length) return;
    var more = series.events_total > events.length ? " (first " + events.length + " of " + series.events_total + ")" : "";
    var rows = events.map(function (e) {
      return el("tr", {"data-kind": e.kind}, [el("td", {text: fmt(e.t, 6)}), el("td", {text: e.kind}),
        el("td", {text: e.instance === null || e.instance === undefined ? "" : e.instance}), el("td", {text: e.text})]);
    });
    var table = el("table", {cls: "ekf-table ekf-events"}, [
      el("thead", null, [el("tr", null, ["time [s]", "kind", "EKF", "text"].map(function (h) { return el("th", {text: h}); }))]),
      el("tbody", null, rows)]);
    root.appendChild(el("section", {cls: "ekf-section"}, [
      el("details", null, [el("summary", {text: "Log messages and estimator events: " + events.length + more}), table])]));
  }

  function renderPlots(root, data) {
    var series = data.series;
    var sec = el("section", {cls: "ekf-section ekf-plots"}, [el("h2", {text: "Plots"}),
      el("p", {cls: "hint", text: "Drag to zoom (all plots of a sensor follow), double-click to reset. " +
                                  "Grey: on ground; dashed purple: primary EKF changed."})]);
    root.appendChild(sec);
    if (!series || !series.streams || typeof uPlot === "undefined") {
      sec.appendChild(el("p", {text: "No plot data."}));
      return;
    }
    var records = {};
    (data.report.sensors || []).forEach(function (r) { records[r.instance + "/" + r.sensor] = r; });
    series.streams.forEach(function (s, idx) {
      var rec = records[s.instance + "/" + s.sensor] || {};
      var box = el("div", {cls: "ekf-stream", "data-instance": s.instance, "data-sensor": s.sensor});
      box.appendChild(el("h3", null, ["EKF " + s.instance + " · " + sensorName(s.sensor) + " ",
        el("span", {cls: "verdict verdict-" + (rec.verdict || "none"), text: rec.verdict || ""})]));
      sec.appendChild(box);
      var group = {key: "ekf-" + idx, plots: [], busy: false};
      s.axes.forEach(function (ax, j) { innovationPlot(box, s, ax, j, group, series); });
      if (s.nis) nisPlot(box, s, group, series);
      if (s.test_ratio) ratioPlot(box, s, group, series);
    });
  }

  function render(root, data) {
    while (root.firstChild) root.removeChild(root.firstChild);
    renderHeader(root, data);
    if (data.report.status === "error") return;
    renderTable(root, data.report);
    renderFindings(root, data.report);
    renderParams(root, data);
    renderDownloads(root, data);
    renderPlots(root, data);
    renderEvents(root, data.series);
    root.setAttribute("data-rendered", "1");
  }

  window.EkfResult = {render: render, headline: headline};

  // the self-contained report carries its data inline: render it on load
  document.addEventListener("DOMContentLoaded", function () {
    var node = document.getElementById("ekf-data");
    var root = document.getElementById("ekf-result");
    if (node && root) render(root, JSON.parse(node.textContent));
  });
})();
