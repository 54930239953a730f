/* The drag-in page: upload logs (several at once), follow each audit's phase, show one result.
 * Each upload is its own entry; one that fails shows its one-line error and the others go on.
 * Log-derived strings only ever reach the DOM as textContent. */
(function () {
  "use strict";
  var list = document.getElementById("uploads");
  var root = document.getElementById("ekf-result");
  var entries = [];
  var selected = null;

  function setText(node, text) { node.textContent = text; }

  function select(entry) {
    selected = entry;
    entries.forEach(function (e) { e.li.classList.toggle("selected", e === entry); });
    if (entry.report) {
      root.setAttribute("data-rendered", "0");
      fetch(entry.links.series).then(function (r) { return r.ok ? r.json() : null; }).then(function (series) {
        if (selected !== entry) return;
        setText(entry.phase, "drawing");
        EkfResult.render(root, {report: entry.report, series: series, links: entry.links,
                                params: entry.params, filename: entry.filename});
        requestAnimationFrame(function () { performance.mark("ekf-drawn:" + entry.filename); });
        setText(entry.phase, entry.report.status + " · " + entry.summary);
        root.setAttribute("data-audit", entry.id);
      });
    } else if (entry.error) {
      EkfResult.render(root, {report: {status: "error", error: entry.error, log: {path: entry.filename}},
                              filename: entry.filename});
    }
  }

  function done(entry, body) {
    entry.id = body.id;
    entry.li.setAttribute("data-id", body.id);
    if (body.phase === "done") {
      entry.report = body.report; entry.links = body.links;
      var s = body.report.sensors || [];
      entry.summary = s.filter(function (x) { return x.verdict === "overconfident" || x.verdict === "underconfident"; })
        .length + " of " + s.length + " streams inconsistent";
      entry.li.setAttribute("data-phase", "done");
      entry.params = body.params;
      if (!selected || selected === entry || !selected.report) select(entry);
    } else {
      entry.error = body.error || ("upload failed");
      entry.li.classList.add("failed");
      entry.li.setAttribute("data-phase", "error");
      setText(entry.phase, entry.error);
      if (!selected || selected === entry) select(entry);
    }
  }

  /* The phase endpoint always answers 200 (so a failed audit is no console error); the full
   * result is fetched once it is done. */
  function poll(entry, id) {
    var base = "/api/audits/" + encodeURIComponent(id);
    fetch(base + "/phase").then(function (r) { return r.json(); }).then(function (p) {
      if (p.phase === "error") { done(entry, {id: id, phase: "error", error: p.error}); return; }
      if (p.phase === "done") {
        fetch(base).then(function (r) { return r.json(); }).then(function (body) { done(entry, body); })
          .catch(function () { done(entry, {id: id, phase: "error", error: entry.filename + ": the server could not send this result"}); });
        return;
      }
      setText(entry.phase, p.phase || "waiting");
      setTimeout(function () { poll(entry, id); }, 200);
    }).catch(function () { setText(entry.phase, "lost the server"); });
  }

  function upload(file) {
    var li = document.createElement("li");
    li.className = "upload";
    var name = document.createElement("span"); name.className = "name"; setText(name, file.name);
    var bar = document.createElement("progress"); bar.max = 1; bar.value = 0;
    var phase = document.createElement("span"); phase.className = "phase"; setText(phase, "uploading");
    li.appendChild(name); li.appendChild(bar); li.appendChild(phase);
    list.appendChild(li);
    var entry = {li: li, phase: phase, filename: file.name};
    entries.push(entry);
    li.addEventListener("click", function () { if (entry.report || entry.error) select(entry); });

    var form = new FormData();
    form.append("file", file, file.name);
    var xhr = new XMLHttpRequest();
    xhr.open("POST", "/api/audits?wait=0");
    xhr.upload.onprogress = function (ev) { if (ev.lengthComputable) bar.value = ev.loaded / ev.total; };
    // marks for benchmarks/bench_web.py: end of the upload -> result drawn
    xhr.upload.onload = function () { performance.mark("ekf-upload-end:" + file.name); };
    xhr.onload = function () {
      bar.value = 1;
      var body = null;
      try { body = JSON.parse(xhr.responseText); } catch (e) { body = {error: "server answered " + xhr.status}; }
      if (xhr.status === 202) { setText(phase, body.phase); poll(entry, body.id); }
      else done(entry, body.id ? body : {id: "", phase: "error", error: body.error || ("HTTP " + xhr.status)});
    };
    xhr.onerror = function () { done(entry, {id: "", phase: "error", error: file.name + ": upload failed"}); };
    xhr.send(form);
  }

  function uploadAll(files) { Array.prototype.forEach.call(files, upload); }

  var input = document.getElementById("file-input");
  input.addEventListener("change", function () { uploadAll(input.files); input.value = ""; });
  var drop = document.getElementById("drop");
  ["dragenter", "dragover"].forEach(function (t) {
    drop.addEventListener(t, function (ev) { ev.preventDefault(); drop.classList.add("over"); });
  });
  ["dragleave", "drop"].forEach(function (t) {
    drop.addEventListener(t, function (ev) { ev.preventDefault(); drop.classList.remove("over"); });
  });
  drop.addEventListener("drop", function (ev) { if (ev.dataTransfer) uploadAll(ev.dataTransfer.files); });
  // a file dropped outside the zone must not navigate away from the page
  window.addEventListener("dragover", function (ev) { ev.preventDefault(); });
  window.addEventListener("drop", function (ev) { ev.preventDefault(); });
})();
