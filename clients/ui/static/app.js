/* adl-motion assistive page. Talks only to its own server (websocket /ws + /api/*), never to zenoh.
 *
 * Input methods, all at once: pointer/touch; keyboard (Tab, arrows, Enter/Space; Esc = STOP);
 * single-switch scanning (two switches: step + select, or one switch with automatic scanning);
 * dwell click for eye gaze. While the arm moves, STOP takes focus and any switch press stops it.
 */
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const SVGNS = "http://www.w3.org/2000/svg";
  const DEFAULTS = { scan: "off", scanInterval: 1.5, dwell: "off", dwellTime: 1.0, stopDwellTime: 0.5, textScale: 1,
                     stepKey: " ", selectKey: "Enter" };
  const LIMITS = { scanInterval: [0.5, 10], dwellTime: [0.3, 5], stopDwellTime: [0.2, 3], textScale: [0.75, 2] };
  const KEYNAMES = { " ": "Space", "Enter": "Enter" };

  let settings = loadSettings();
  let state = null;
  let ws = null, wsOk = false, wsRetry = 500, everConnected = false;
  let screen = null, settingsOpen = false;
  let previews = {}, previewWanted = null, drawnPreview = null;
  let adlSig = null, bannerText = null, lastAnnounce = "";
  let scanIndex = 0, scanTimer = null;
  let dwellEl = null, dwellTimer = null, dwellUsed = null;
  let faultConfirm = false;  // the clear-fault confirmation is open (this page only)
  const stopBtn = $("stop-btn");
  window.__adl = { lastActivated: null, settings: () => settings, state: () => state };

  // ---------------------------------------------------------------- settings
  function loadSettings() {
    let s = Object.assign({}, DEFAULTS);
    const q = new URLSearchParams(location.search);
    if (q.get("reset") === "1") { try { localStorage.removeItem("adl-ui"); } catch (e) { /* private mode */ } }
    try { Object.assign(s, JSON.parse(localStorage.getItem("adl-ui") || "{}")); } catch (e) { /* ignore */ }
    if (q.get("scan")) s.scan = q.get("scan");
    if (q.get("scan_interval")) s.scanInterval = parseFloat(q.get("scan_interval"));
    if (q.get("dwell")) s.dwell = q.get("dwell") === "1" || q.get("dwell") === "on" ? "on" : "off";
    if (q.get("dwell_s")) s.dwellTime = parseFloat(q.get("dwell_s"));
    if (q.get("stop_dwell_s")) s.stopDwellTime = parseFloat(q.get("stop_dwell_s"));
    if (q.get("step_key")) s.stepKey = q.get("step_key") === "Space" ? " " : q.get("step_key");
    if (q.get("select_key")) s.selectKey = q.get("select_key") === "Space" ? " " : q.get("select_key");
    for (const k in LIMITS) s[k] = clamp(Number(s[k]) || DEFAULTS[k], LIMITS[k]);
    if (!["off", "step", "auto"].includes(s.scan)) s.scan = "off";
    return s;
  }
  function clamp(v, [lo, hi]) { return Math.min(hi, Math.max(lo, Math.round(v * 100) / 100)); }
  function saveSettings() {
    try { localStorage.setItem("adl-ui", JSON.stringify(settings)); } catch (e) { /* ignore */ }
    applySettings();
  }
  function applySettings() {
    document.documentElement.style.setProperty("--scale", settings.textScale);
    document.querySelectorAll("[data-set]").forEach((b) => {
      b.setAttribute("aria-pressed", String(settings[b.dataset.set] === b.dataset.value));
    });
    $("val-scanInterval").textContent = `${settings.scanInterval.toFixed(2)} s per item`;
    $("val-dwellTime").textContent = `${settings.dwellTime.toFixed(1)} s`;
    $("val-stopDwellTime").textContent = `${settings.stopDwellTime.toFixed(1)} s`;
    $("val-textScale").textContent = `${Math.round(settings.textScale * 100)} %`;
    $("kbd-step").textContent = KEYNAMES[settings.stepKey] || settings.stepKey;
    $("kbd-select").textContent = KEYNAMES[settings.selectKey] || settings.selectKey;
    document.body.classList.toggle("scanning", settings.scan !== "off");
    if (settings.scan === "off") clearScan();
    restartAutoScan();
  }

  // ---------------------------------------------------------------- connection
  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    ws = new WebSocket(`${proto}//${location.host}/ws`);
    ws.onopen = () => { wsOk = true; everConnected = true; wsRetry = 500; render(); };
    ws.onmessage = (m) => {
      const doc = JSON.parse(m.data);
      if (doc.type === "state") { state = doc.state; render(); }
    };
    ws.onclose = () => {
      wsOk = false; render();
      setTimeout(connect, wsRetry); wsRetry = Math.min(wsRetry * 2, 3000);
    };
    ws.onerror = () => { /* onclose follows */ };
  }
  setInterval(() => { if (ws && ws.readyState === 1) ws.send('{"type":"hb"}'); }, 500);

  async function post(path, doc) {
    try {
      const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" },
                                    body: JSON.stringify(doc || {}) });
      const reply = await r.json();
      if (reply && reply.ok === false && reply.error) announce(reply.error.message, true);
      return reply;
    } catch (e) {
      announce("This screen cannot reach the arm helper.", true);
      return null;
    }
  }

  function doStop() {
    stopBtn.classList.add("pressed");
    setTimeout(() => stopBtn.classList.remove("pressed"), 600);
    if (ws && ws.readyState === 1) { try { ws.send('{"type":"stop"}'); } catch (e) { /* the POST still goes */ } }
    post("/api/stop", {}).then((r) => {
      if (r && r.ok === false) showBanner(r.error.message, true);
    });
    if (state && state.phase === "executing") { state.phase = "stopping"; render(); }
    announce("Stopping the arm.");
  }
  window.__adl.stop = doStop;

  // ---------------------------------------------------------------- actions
  function act(el) {
    window.__adl.lastActivated = el.dataset.adl || el.dataset.action || el.id || el.textContent.trim();
    if (el === stopBtn) return doStop();
    if (el.dataset.adl) return post("/api/select", { adl: el.dataset.adl });
    if (el.dataset.set) { settings[el.dataset.set] = el.dataset.value; saveSettings(); return; }
    if (el.dataset.step) {
      const k = el.dataset.step;
      settings[k] = clamp(settings[k] + parseFloat(el.dataset.delta), LIMITS[k]);
      saveSettings(); return;
    }
    switch (el.dataset.action) {
      case "back": return post("/api/back");
      case "rest": return post("/api/select", { adl: "rest" });
      case "retry": return state && state.task && post("/api/select", { adl: state.task.id });
      case "execute":
        if (!state || !state.plan) return;
        el.disabled = true;
        return post("/api/execute", { plan_id: state.plan.plan_id }).then(() => { el.disabled = false; });
      case "clear-fault": faultConfirm = true; render(); return focusScreen($("clear-yes"));
      case "clear-fault-cancel": faultConfirm = false; render(); return focusScreen($("screen-fault").querySelector("[data-action=clear-fault]"));
      case "clear-fault-confirm":
        el.disabled = true;
        return post("/api/clear_fault").then(() => { el.disabled = false; faultConfirm = false; render(); });
      case "close-settings": return toggleSettings(false);
    }
    if (el.id === "settings-btn") return toggleSettings(!settingsOpen);
  }
  document.addEventListener("click", (e) => {
    const el = e.target.closest("button");
    if (!el || el.disabled) return;
    act(el);
  });
  function toggleSettings(open) {
    settingsOpen = open;
    $("settings-btn").setAttribute("aria-expanded", String(open));
    $("settings-btn").textContent = open ? "Close settings" : "Settings";
    render();
  }

  // ---------------------------------------------------------------- rendering
  function moving() { return !!state && (state.phase === "executing" || state.phase === "stopping"); }
  function screenFor(phase) {
    if (settingsOpen && !moving()) return "settings";
    if (phase === "stopping") return "executing";
    return phase || "choose";
  }

  function render() {
    renderBanner();
    if (!state) return;
    const want = screenFor(state.phase);
    document.querySelectorAll("main > .screen").forEach((s) => { s.hidden = s.id !== (want === "settings" ? "settings" : `screen-${want}`); });
    const title = state.task ? state.task.title : "";
    document.querySelectorAll(".task-title").forEach((t) => { t.textContent = title; });
    renderConn();
    if (want === "choose") renderChoose();
    if (want === "preview") renderPreview();
    if (want === "plan_failed") renderFailed();
    if (want === "executing") renderExecuting();
    if (want === "finished") renderFinished();
    if (want === "fault") renderFault();
    stopBtn.classList.toggle("armed", moving());
    document.querySelectorAll(".rest-action").forEach((b) => { b.hidden = state.arm.at_rest !== false; });
    if (want !== screen) { const prev = screen; screen = want; onScreenChange(prev, want); }
  }

  function renderConn() {
    const s = $("conn-service"), a = $("conn-arm");
    s.className = "pill " + (state.service.connected ? "ok" : "bad");
    s.textContent = state.service.connected ? "Service: connected" : "Service: not connected";
    a.className = "pill " + (state.arm.connected ? "ok" : "bad");
    a.textContent = state.arm.connected ? "Arm: connected" : "Arm: not connected";
  }

  function renderBanner() {
    let text = null, bad = true;
    if (!wsOk && everConnected) text = "This screen lost its connection to the arm helper. If the arm was moving, it has been stopped. Reconnecting…";
    else if (!wsOk) text = "Connecting to the arm helper…";
    else if (state && !state.service.connected) text = "No connection to the arm service. The arm cannot be moved from this screen. If it was moving, it stops by itself.";
    else if (state && !state.arm.connected) text = "The arm is not connected. Check that it is switched on. Tasks cannot be started until it is back.";
    else bad = false;
    if (!wsOk && !everConnected) bad = false;
    const b = $("banner");
    if (text !== bannerText) {
      bannerText = text;
      b.hidden = !text;
      b.textContent = text || "";
      b.classList.toggle("bad", bad);
    }
  }
  function showBanner(text, bad) {
    const b = $("banner");
    bannerText = text; b.hidden = false; b.textContent = text; b.classList.toggle("bad", !!bad);
  }

  function renderChoose() {
    const feas = state.adls.filter((a) => a.status !== "infeasible");
    const bad = state.adls.filter((a) => a.status === "infeasible");
    const sig = JSON.stringify([feas.map((a) => [a.id, a.status, a.duration_s, a.note]), bad.map((a) => [a.id, a.reason_text]), state.arm.connected]);
    $("checking").textContent = state.checking > 0
      ? `Checking which tasks are possible… ${state.adls.length - state.checking} of ${state.adls.length} checked.`
      : (feas.length ? "Tasks the arm can do are listed first." : "");
    $("choose-rest").hidden = state.arm.at_rest !== false;
    $("choose-notice").hidden = !state.notice;
    $("notice-heading").textContent = state.notice ? `${state.notice.heading}.` : "";
    $("notice-text").textContent = state.notice ? state.notice.text : "";
    if (sig === adlSig) return;
    adlSig = sig;
    const keep = document.activeElement && document.activeElement.dataset ? document.activeElement.dataset.adl : null;
    const list = $("adl-list");
    list.replaceChildren(...feas.map((a) => {
      const li = document.createElement("li");
      if (a.status === "feasible") {
        const b = document.createElement("button");
        b.type = "button"; b.className = "btn adl"; b.dataset.adl = a.id;
        const t = document.createElement("span"); t.className = "adl-title"; t.textContent = a.title;
        const m = document.createElement("span"); m.className = "adl-meta";
        m.textContent = `Takes about ${Math.round(a.duration_s)} seconds` + (a.note ? `. ${a.note}` : "");
        const pt = document.createElement("span"); pt.className = "adl-paper"; pt.textContent = a.paper_title || "";
        b.append(t, pt, m);
        li.append(b);
      } else {
        li.className = "checking";
        li.textContent = `${a.title}: ${a.status === "unknown" ? (a.reason_text || "not checked yet") : "checking…"}`;
      }
      return li;
    }));
    $("h-infeasible").hidden = bad.length === 0;
    $("infeasible-list").replaceChildren(...bad.map((a) => {
      const li = document.createElement("li");
      li.dataset.adlInfeasible = a.id;
      const t = document.createElement("span"); t.className = "title"; t.textContent = a.title;
      const pt = document.createElement("span"); pt.className = "adl-paper"; pt.textContent = a.paper_title || "";
      const w = document.createElement("span"); w.className = "why"; w.textContent = a.reason_text;
      li.append(t, pt, w);
      return li;
    }));
    if (keep) { const el = list.querySelector(`[data-adl="${keep}"]`); if (el) el.focus(); }
    if (settings.scan !== "off") refreshScan();
  }

  function renderPreview() {
    const p = state.plan;
    if (!p) return;
    $("preview-duration").textContent = `Takes about ${Math.round(p.duration_s)} seconds.`;
    $("preview-note").textContent = p.note || "";  // the way it is done and what is left out (variant, caveat)
    const pv = previews[p.plan_id];
    if (!pv) { loadPreview(p.plan_id); return; }
    if (drawnPreview === p.plan_id) return;
    drawnPreview = p.plan_id;
    $("preview-steps").replaceChildren(...pv.steps.map((s) => { const li = document.createElement("li"); li.textContent = s; return li; }));
    $("preview-clearance").replaceChildren(...(pv.clearance_text || []).map((line) => {
      const d = document.createElement("span"); d.className = "clearance-line"; d.textContent = line; return d;
    }));
    $("preview-desc").textContent = pv.description;
    drawViews($("preview-views"), pv, "pv");
  }
  function loadPreview(id) {
    if (previewWanted === id) return;
    previewWanted = id;
    fetch(`/api/preview/${encodeURIComponent(id)}`).then((r) => r.json()).then((pv) => {
      if (pv && pv.views) { previews = { [id]: pv }; previewWanted = null; render(); }
    }).catch(() => { previewWanted = null; });
  }

  function renderFailed() {
    const m = state.message || {};
    $("h-failed").textContent = m.heading || "Not possible right now";
    $("failed-text").textContent = m.text || "";
    $("failed-facts").replaceChildren(...factRows(m.facts));
    $("failed-details").textContent = m.details || "";
  }

  function renderExecuting() {
    const ex = state.execution;
    const stopping = state.phase === "stopping";
    $("exec-verb").textContent = stopping ? "Stopping" : "Moving";
    if (ex) {
      const pct = Math.round(100 * ex.fraction);
      $("progress").setAttribute("aria-valuenow", String(pct));
      $("progress").setAttribute("aria-valuetext", `${pct} percent done`);
      $("progress").querySelector(".bar").style.width = `${pct}%`;
      $("exec-remaining").textContent = stopping ? "The arm is braking to a stop." : `${pct} % done, about ${Math.round(ex.remaining_s)} seconds left.`;
      const pv = previews[ex.plan_id];
      const host = $("exec-views");
      if (pv && host.dataset.plan !== ex.plan_id) { host.dataset.plan = ex.plan_id; drawViews(host, pv, "ex"); }
      if (pv) updateLive("ex");
    }
  }

  function factRows(rows) {
    return (rows || []).map(([k, v]) => {
      const tr = document.createElement("tr");
      const th = document.createElement("th"); th.scope = "row"; th.textContent = k;
      const td = document.createElement("td"); td.textContent = v;
      tr.append(th, td);
      return tr;
    });
  }

  function renderFault() {
    const f = state.fault || {};
    const c = f.clearing || {};
    const r = state.result;
    $("fault-result").hidden = !r;
    $("fault-result").textContent = r ? `${r.heading}. ${r.text}` : "";
    $("fault-text").textContent = f.text || "";
    const refused = c.status === "refused";
    $("fault-refused").hidden = !refused;
    $("fault-refused").textContent = refused ? `The fault was not cleared: ${c.text}` : "";
    $("fault-ask").hidden = faultConfirm;
    $("fault-confirm").hidden = !faultConfirm;
    $("clear-yes").disabled = c.status === "clearing";
    $("clear-yes").textContent = c.status === "clearing" ? "Clearing the fault…" : "Yes, clear the fault";
    const rows = [...(f.facts || []), ...(refused ? [["clear refused", c.code], ...(c.facts || []).slice(1)] : [])];
    $("fault-facts").replaceChildren(...factRows(rows));
    $("fault-details").textContent = [f.details, refused ? c.details : ""].filter(Boolean).join(" — ");
  }

  function renderFinished() {
    const r = state.result || {};
    $("h-finished").textContent = r.heading || "Finished";
    $("finished-text").textContent = r.text || "";
    updateLive("ex");
  }

  // ---------------------------------------------------------------- drawing
  function el(name, attrs, parent) {
    const e = document.createElementNS(SVGNS, name);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }
  const pts = (a) => a.map((p) => `${p[0]},${p[1]}`).join(" ");
  const VIEW_TEXT = { top: ["Seen from above", "front of the wheelchair is up"], side: ["Seen from the right side", "front is to the right"] };

  function drawViews(host, pv, prefix) {
    host.replaceChildren();
    for (const view of ["top", "side"]) {
      const v = pv.views[view];
      const fig = document.createElement("figure");
      const capId = `${prefix}-cap-${view}`;
      const svg = el("svg", { class: "view", viewBox: v.bounds.join(" "), preserveAspectRatio: "xMidYMid meet",
                              role: "img", "aria-labelledby": capId, id: `${prefix}-svg-${view}` });
      const [x0, y0, w, h] = v.bounds;
      const fs = Math.max(w, h) / 22;
      if (view === "side") el("line", { x1: x0, y1: 0, x2: x0 + w, y2: 0, class: "floor", "stroke-width": 3, "vector-effect": "non-scaling-stroke" }, svg);
      for (const s of v.shapes) {
        const poly = el("polygon", { points: pts(s.points), class: `k-${s.kind}`, "stroke-width": 1.5, "vector-effect": "non-scaling-stroke" }, svg);
        el("title", {}, poly).textContent = s.label;
      }
      el("polyline", { points: pts(v.arm_start), class: "arm-start", "stroke-width": 4, "vector-effect": "non-scaling-stroke" }, svg);
      el("polyline", { points: pts(v.arm_end), class: "arm-end", "stroke-width": 5, "vector-effect": "non-scaling-stroke" }, svg);
      el("polyline", { points: pts(v.path), class: "path-halo", "stroke-width": 12, "stroke-linejoin": "round", "vector-effect": "non-scaling-stroke" }, svg);
      el("polyline", { points: pts(v.path), class: "path", "stroke-width": 6, "stroke-linejoin": "round", "vector-effect": "non-scaling-stroke" }, svg);
      const a = v.path[0], b = v.path[v.path.length - 1], r = Math.max(w, h) / 45;
      el("circle", { cx: a[0], cy: a[1], r: r, class: "mark-start", "stroke-width": 2, "vector-effect": "non-scaling-stroke" }, svg);
      el("rect", { x: b[0] - r, y: b[1] - r, width: 2 * r, height: 2 * r, class: "mark-goal", "stroke-width": 2, "vector-effect": "non-scaling-stroke" }, svg);
      el("circle", { cx: a[0], cy: a[1], r: r * 0.8, class: "mark-live", id: `${prefix}-live-${view}`, visibility: "hidden", "stroke-width": 2, "vector-effect": "non-scaling-stroke" }, svg);
      const lab = el("text", { x: x0 + fs * 0.4, y: y0 + fs * 1.2, class: "vlabel", "font-size": fs }, svg);
      lab.textContent = view === "top" ? "\u2191 Front" : "Front \u2192";
      const cap = document.createElement("figcaption");
      cap.id = capId;
      cap.textContent = `${VIEW_TEXT[view][0]} (${VIEW_TEXT[view][1]}): the yellow line is the path of the gripper, from the white dot to the yellow square.`;
      fig.append(svg, cap);
      host.append(fig);
    }
    const legend = document.createElement("ul");
    legend.className = "legend";
    legend.setAttribute("aria-label", "Legend");
    for (const [cls, text] of [["#ffd60a", "Gripper path"], ["#ffffff", "Start"], ["#2f6cb3", "You"], ["#4b5563", "Wheelchair"],
                               ["#7a5a2e", "Things around you"], ["#ff9f1c", "Arm at the end"], ["#ff4fd8", "Arm now"]]) {
      const li = document.createElement("li");
      const sw = document.createElement("span"); sw.className = "sw"; sw.style.background = cls; sw.setAttribute("aria-hidden", "true");
      li.append(sw, document.createTextNode(text));
      legend.append(li);
    }
    host.append(legend);
  }

  function updateLive(prefix) {
    if (!state || !state.live) return;
    for (const view of ["top", "side"]) {
      const c = document.getElementById(`${prefix}-live-${view}`);
      if (!c) continue;
      c.setAttribute("cx", state.live[view][0]); c.setAttribute("cy", state.live[view][1]);
      c.setAttribute("visibility", "visible");
    }
  }

  // ---------------------------------------------------------------- screens, focus, announcements
  function onScreenChange(prev, now) {
    const heading = { choose: "h-choose", planning: "h-planning", preview: "h-preview", plan_failed: "h-failed",
                      executing: "h-exec", finished: "h-finished", fault: "h-fault", settings: "h-settings" }[now];
    const msgs = { planning: "Planning the motion.", preview: "The motion is ready. Check it, then start it.",
                   plan_failed: state && state.message ? `Not possible: ${state.message.text}` : "Not possible.",
                   executing: "The arm is moving. Press STOP at any time.",
                   finished: state && state.result ? `${state.result.heading}. ${state.result.text}` : "Finished.",
                   fault: state && state.fault ? `The arm reports a fault. ${state.fault.text}` : "The arm reports a fault.",
                   choose: state && state.notice ? `${state.notice.heading}. Choose a task.` : "Choose a task.",
                   settings: "Settings." };
    faultConfirm = false;
    if (now === "executing") {
      stopBtn.focus();  // any Enter or Space now stops
    } else if (heading && prev !== null) {
      $(heading).focus();
    }
    announce(msgs[now] || "");
    if (settings.scan !== "off") { scanIndex = now === "executing" ? 0 : 1; refreshScan(); restartAutoScan(); }
    dwellUsed = null;
  }

  function focusScreen(e) {  // a control that appeared on this screen: focus it (and the scan highlight)
    if (!e) return;
    if (settings.scan !== "off") { const items = scanItems(); highlight(items, Math.max(0, items.indexOf(e))); } else e.focus();
  }

  function announce(text, urgent) {
    if (!text || text === lastAnnounce) return;
    lastAnnounce = text;
    const a = $("announce");
    a.textContent = "";
    setTimeout(() => { a.textContent = text; }, 50);
    if (urgent) showBanner(text, true);
  }

  // ---------------------------------------------------------------- scanning
  function visible(e) { return !!(e.offsetWidth || e.offsetHeight || e.getClientRects().length) && !e.closest("[hidden]"); }
  function scanItems() {
    const scr = screen === "settings" ? $("settings") : $(`screen-${screen}`);
    const inner = scr ? [...scr.querySelectorAll("button, summary")].filter((e) => !e.disabled && visible(e)) : [];
    return [stopBtn, ...inner, ...(moving() ? [] : [$("settings-btn")])];
  }
  function clearScan() { document.querySelectorAll(".scan-current").forEach((e) => e.classList.remove("scan-current")); }
  function refreshScan() {
    const items = scanItems();
    if (!items.length) return;
    const cur = document.querySelector(".scan-current");
    if (cur && items.includes(cur)) { scanIndex = items.indexOf(cur); return; }
    const key = cur && cur.dataset && cur.dataset.adl;
    const same = key ? items.findIndex((e) => e.dataset.adl === key) : -1;
    highlight(items, same >= 0 ? same : Math.min(scanIndex, items.length - 1));
  }
  function highlight(items, i) {
    clearScan();
    scanIndex = ((i % items.length) + items.length) % items.length;
    const e = items[scanIndex];
    e.classList.add("scan-current");
    e.focus({ preventScroll: true });
    e.scrollIntoView({ block: "nearest" });
  }
  function stepScan(d) { const items = scanItems(); highlight(items, scanIndex + d); }
  function activateCurrent() {
    const items = scanItems();
    const cur = items[scanIndex] || items[0];
    if (cur) act(cur);
  }
  function restartAutoScan() {
    if (scanTimer) clearInterval(scanTimer);
    scanTimer = null;
    if (settings.scan === "auto") {
      scanTimer = setInterval(() => { if (!moving()) stepScan(1); }, settings.scanInterval * 1000);
    }
  }

  // ---------------------------------------------------------------- keys
  const MOVING_STOP_KEYS = new Set(["Escape", " ", "Enter", "s", "S", "Pause"]);
  function onKeyDown(e) {
    if (e.key === "Escape" || (moving() && MOVING_STOP_KEYS.has(e.key))) {
      e.preventDefault(); e.stopPropagation();
      if (!e.repeat) doStop();
      return;
    }
    if (settings.scan !== "off" && (e.key === settings.stepKey || e.key === settings.selectKey)) {
      e.preventDefault(); e.stopPropagation();
      if (e.repeat) return;
      if (settings.scan === "auto") { activateCurrent(); restartAutoScan(); return; }
      if (e.key === settings.stepKey) stepScan(e.shiftKey ? -1 : 1); else activateCurrent();
      return;
    }
    if (["ArrowDown", "ArrowUp", "ArrowRight", "ArrowLeft"].includes(e.key)) {
      const a = document.activeElement;
      const group = a && a.closest(".adl-list, .actions, .row");
      if (!group) return;
      const btns = [...group.querySelectorAll("button")].filter((b) => !b.disabled && visible(b));
      const i = btns.indexOf(a);
      if (i < 0) return;
      const d = e.key === "ArrowDown" || e.key === "ArrowRight" ? 1 : -1;
      btns[(i + d + btns.length) % btns.length].focus();
      e.preventDefault();
    }
  }
  function onKeyUp(e) {
    if (settings.scan !== "off" && (e.key === settings.stepKey || e.key === settings.selectKey)) { e.preventDefault(); e.stopPropagation(); }
    if (moving() && MOVING_STOP_KEYS.has(e.key)) { e.preventDefault(); e.stopPropagation(); }
  }
  window.addEventListener("keydown", onKeyDown, true);
  window.addEventListener("keyup", onKeyUp, true);

  // ---------------------------------------------------------------- dwell
  function startDwell(t) {
    cancelDwell();
    dwellEl = t;
    const ms = 1000 * (t === stopBtn ? settings.stopDwellTime : settings.dwellTime);
    t.style.setProperty("--dwell", `${ms}ms`);
    t.classList.add("dwelling");
    dwellTimer = setTimeout(() => {
      t.classList.remove("dwelling");
      dwellUsed = t; dwellEl = null;
      if (!t.disabled && visible(t)) act(t);
    }, ms);
  }
  function cancelDwell() {
    if (dwellTimer) clearTimeout(dwellTimer);
    if (dwellEl) dwellEl.classList.remove("dwelling");
    dwellEl = null; dwellTimer = null;
  }
  document.addEventListener("pointerover", (e) => {
    if (settings.dwell !== "on") return;
    const t = e.target.closest("button");
    if (!t || t.disabled || t === dwellEl || t === dwellUsed) return;
    startDwell(t);
  });
  document.addEventListener("pointerout", (e) => {
    const t = e.target.closest("button");
    if (!t) return;
    if (e.relatedTarget && t.contains(e.relatedTarget)) return;
    if (t === dwellEl) cancelDwell();
    if (t === dwellUsed) dwellUsed = null;
  });

  // ---------------------------------------------------------------- start
  applySettings();
  render();
  connect();
  setInterval(() => { if (!wsOk) fetch("/api/state").then((r) => r.json()).then((s) => { state = s; render(); }).catch(() => {}); }, 2000);
})();
