// Robo-ABC memory browser. Plain JS, no build step, nothing fetched from elsewhere.
//
// Every API call goes through api(): it adds "Authorization: Bearer <token>" when the user
// has entered a token (kept in sessionStorage, so it lives as long as the tab), and turns the
// API's {"error": {"code", "message"}} into an ApiError. Crops are fetched the same way and
// shown as blob: URLs, since an <img src> cannot send the header.
"use strict";

(function () {
  const TOKEN_KEY = "robo-abc-api-token";
  const PAGE = 60; // records per page of the grid
  const $ = (sel) => document.querySelector(sel);

  // ------------------------------------------------------------------ DOM helpers
  function el(tag, attrs, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") e.className = v;
      else if (k === "text") e.textContent = v;
      else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
      else if (k === "dataset") Object.assign(e.dataset, v);
      else e.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children.flat()) {
      if (c === null || c === undefined || c === false) continue;
      e.append(c instanceof Node ? c : document.createTextNode(String(c)));
    }
    return e;
  }
  const clear = (node) => { while (node.firstChild) node.removeChild(node.firstChild); return node; };
  const fmt = (v, nd = 3) => (typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(nd)) : (v ?? "–"));
  const shortId = (id) => String(id || "").slice(0, 10);
  const plural = (n, one, many) => `${n} ${n === 1 ? one : (many || one + "s")}`;
  function when(iso) {
    if (!iso) return "–";
    const d = new Date(iso);
    return isNaN(d) ? String(iso) : d.toISOString().replace("T", " ").replace(/\.\d+Z$/, "Z").replace(/Z$/, " UTC");
  }

  // ------------------------------------------------------------------ the one fetch wrapper
  class ApiError extends Error {
    constructor(status, code, message) { super(message); this.status = status; this.code = code; }
  }
  const getToken = () => sessionStorage.getItem(TOKEN_KEY) || "";

  async function api(path, opts = {}) {
    const headers = new Headers(opts.headers || {});
    const token = getToken();
    if (token) headers.set("Authorization", "Bearer " + token);
    let resp;
    try {
      resp = await fetch(path, { cache: "no-store", ...opts, headers });
    } catch (e) {
      throw new ApiError(0, "network", "the server cannot be reached (" + e.message + ")");
    }
    if (!resp.ok) {
      let code = "http_" + resp.status, message = resp.statusText || "request failed";
      try {
        const j = await resp.json();
        if (j && j.error) { code = j.error.code; message = j.error.message; }
      } catch (_) { /* not JSON */ }
      if (resp.status === 401) askForToken(!!token);
      throw new ApiError(resp.status, code, message);
    }
    return resp;
  }
  const apiJSON = async (path, opts) => (await api(path, opts)).json();

  // blob: URLs by group, released when the group is redrawn
  const blobs = {};
  function releaseBlobs(group) {
    for (const u of blobs[group] || []) URL.revokeObjectURL(u);
    blobs[group] = [];
  }
  async function cropInto(img, id, group, query) {
    // crops of a content-hash id never change: the browser may keep them
    const resp = await api(`/v1/memory/records/${encodeURIComponent(id)}/crop.png?${query}`, { cache: "default" });
    const url = URL.createObjectURL(await resp.blob());
    (blobs[group] = blobs[group] || []).push(url);
    img.src = url;
  }
  function cropImg(id, group, query, alt) {
    const img = el("img", { class: "crop", alt: alt || `crop of ${id}`, dataset: { id } });
    cropInto(img, id, group, query).catch((e) => {
      img.replaceWith(el("div", { class: "err", text: e.status === 401 ? "token needed" : e.message }));
    });
    return img;
  }

  // ------------------------------------------------------------------ banner and token
  function banner(msg, kind) {
    const b = $("#banner");
    if (!msg) { b.classList.add("hidden"); return; }
    b.textContent = msg;
    b.className = "banner" + (kind === "info" ? " info" : "");
  }
  let asked = false;
  function askForToken(hadToken) {
    if (asked) return;
    asked = true;
    banner(hadToken
      ? "The access token was refused (401). Enter the server's token in the field at the top right and press Use."
      : "This server needs an access token (401). Enter it in the \"Access token\" field at the top right and press Use.");
    $("#token-form").classList.add("attention");
    $("#token").focus();
  }
  function showError(e) {
    if (e && e.status === 401) return; // askForToken has said it
    banner(`Error: ${e && e.message ? e.message : e}${e && e.code ? " (" + e.code + ")" : ""}`);
  }
  function initToken() {
    const form = $("#token-form"), input = $("#token");
    input.value = getToken();
    form.classList.toggle("set", !!getToken());
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      const t = input.value.trim();
      if (t) sessionStorage.setItem(TOKEN_KEY, t); else sessionStorage.removeItem(TOKEN_KEY);
      form.classList.remove("attention");
      form.classList.toggle("set", !!t);
      asked = false;
      banner(null);
      loadAll();
    });
    $("#token-clear").addEventListener("click", () => {
      sessionStorage.removeItem(TOKEN_KEY);
      input.value = "";
      form.classList.remove("set");
      asked = false;
      banner("Token forgotten for this tab.", "info");
    });
  }

  // ------------------------------------------------------------------ tabs
  function initTabs() {
    for (const b of document.querySelectorAll(".tabs button")) {
      b.addEventListener("click", () => showTab(b.dataset.tab));
    }
  }
  function showTab(name) {
    for (const b of document.querySelectorAll(".tabs button")) b.classList.toggle("active", b.dataset.tab === name);
    for (const s of document.querySelectorAll("main > .tab")) s.classList.toggle("hidden", s.id !== "tab-" + name);
    if (name === "rejects") loadRejects().catch(showError);
    if (name === "playground") drawCanvas();
  }

  // ------------------------------------------------------------------ summary
  async function loadSummary() {
    const box = $("#summary");
    let health = null, stats = null;
    try { health = await apiJSON("/v1/health"); } catch (e) { showError(e); }
    try { stats = await apiJSON("/v1/memory/stats"); } catch (e) { showError(e); }
    clear(box);
    const chip = (label, value, cls) => box.append(el("span", { class: "chip " + (cls || "") }, el("b", { text: value }), label));
    const n = stats ? stats.records : health && health.memories;
    if (n !== undefined && n !== null) chip(n === 1 ? "memory" : "memories", n);
    if (stats) {
      chip(stats.categories.length === 1 ? "category" : "categories", stats.categories.length);
      chip(stats.sources === 1 ? "source" : "sources", stats.sources);
      const nr = (stats.rejects || []).reduce((a, r) => a + r.n, 0);
      chip(nr === 1 ? "reject" : "rejects", nr, nr ? "warn" : "");
    }
    const enc = (stats && stats.encoder_id) || (health && health.encoder_id);
    if (enc) box.append(el("span", { class: "chip enc", title: "encoder id: every memory's embedding comes from it" }, "encoder ", el("b", { text: enc })));
    if (health) box.append(el("span", { class: "chip muted", title: "server version" }, "v" + health.version));
    if (stats && stats.updated_at) box.append(el("span", { class: "chip muted", title: "store last updated" }, "updated " + when(stats.updated_at)));
    if (!health && !stats) box.append(el("span", { class: "chip warn" }, "no summary"));
  }

  // ------------------------------------------------------------------ categories and the grid
  const state = { category: null, offset: 0, total: 0, selected: null, categories: [] };

  async function loadCategories() {
    const list = $("#cat-list");
    let data;
    try {
      data = await apiJSON("/v1/memory/categories");
    } catch (e) {
      clear(list).append(el("li", { class: "muted", text: e.status === 401 ? "token needed" : "could not load" }));
      throw e;
    }
    state.categories = data.categories;
    clear(list);
    const dl = clear($("#pg-categories"));
    if (!data.categories.length) list.append(el("li", { class: "muted", text: "the store is empty" }));
    for (const c of data.categories) {
      list.append(el("li", {
        dataset: { name: c.name }, title: `${plural(c.count, "memory", "memories")} from ${plural(c.sources, "source")}`,
        onclick: () => selectCategory(c.name),
      }, el("span", { class: "name", text: c.name }), el("span", { class: "count", text: c.count })));
      dl.append(el("option", { value: c.name }));
    }
    const keep = data.categories.find((c) => c.name === state.category);
    if (keep) await selectCategory(keep.name, true);
    else if (data.categories.length) await selectCategory(data.categories[0].name);
  }

  async function selectCategory(name, keepSelected) {
    state.category = name;
    state.offset = 0;
    if (!keepSelected) state.selected = null;
    for (const li of document.querySelectorAll("#cat-list li")) li.classList.toggle("active", li.dataset.name === name);
    $("#grid-title").textContent = name;
    clear($("#grid"));
    releaseBlobs("grid");
    await loadPage();
  }

  async function loadPage() {
    const cat = state.category;
    const q = new URLSearchParams({ category: cat, limit: PAGE, offset: state.offset });
    const data = await apiJSON("/v1/memory/records?" + q);
    if (cat !== state.category) return; // another category was chosen meanwhile
    state.total = data.total;
    const grid = $("#grid");
    for (const r of data.records) {
      grid.append(card(r));
    }
    state.offset += data.records.length;
    $("#grid-count").textContent = `${state.offset} of ${plural(data.total, "memory", "memories")}`;
    $("#more").classList.toggle("hidden", state.offset >= data.total);
    if (!state.selected && data.records.length) showDetail(data.records[0]);
  }

  function card(r) {
    return el("figure", {
      class: "card" + (state.selected === r.id ? " active" : ""), dataset: { id: r.id }, tabindex: "0",
      title: r.source_uri, onclick: () => showDetail(r),
      onkeydown: (ev) => { if (ev.key === "Enter") showDetail(r); },
    },
    el("div", { class: "thumb" }, cropImg(r.id, "grid", "size=192")),
    el("figcaption", {},
      el("div", { class: "id", text: shortId(r.id) }),
      el("div", { class: "sub", text: `F_j ${r.frame_contact} · F_c ${r.frame_clear} · ${r.hand_side}` })));
  }

  // ------------------------------------------------------------------ detail panel
  function showDetail(r) {
    state.selected = r.id;
    for (const c of document.querySelectorAll("#grid .card")) c.classList.toggle("active", c.dataset.id === r.id);
    const panel = clear($("#detail"));
    releaseBlobs("detail");
    const big = el("div", { class: "big" });
    const setImg = (raw) => {
      clear(big).append(cropImg(r.id, "detail", raw ? "raw=1" : "size=384", `memory ${r.id}`));
    };
    const cb = el("input", { type: "checkbox", id: "detail-points", checked: true, onchange: (ev) => setImg(!ev.target.checked) });
    setImg(false);
    const mono = (v) => el("span", { class: "mono", text: v });
    const rows = [
      ["group", "Memory"],
      ["id", mono(r.id)],
      ["category", r.category],
      ["crop", `${r.crop_size[0]}×${r.crop_size[1]} px ${r.crop_format}, box [${r.crop_box.map((v) => fmt(v, 1)).join(", ")}]`],
      ["contact points", r.contact_points.map((p) => `(${fmt(p[0], 1)}, ${fmt(p[1], 1)})`).join(" ")],
      ["their mean", `(${fmt(r.contact_mean[0], 1)}, ${fmt(r.contact_mean[1], 1)})`],
      ["group", "Provenance"],
      ["source", mono(r.source_uri)],
      ["source hash", mono(r.source_hash)],
      ["contact frame F_j", r.frame_contact],
      ["clear frame F_c", r.frame_clear],
      ["hand side", r.hand_side],
      ["contact state", r.contact_state],
      ["detector", r.detector],
      ["group", "Quality"],
      ["blur score", Number(r.blur_score).toFixed(2)],
      ["homography inliers", r.homography_inliers],
      ["reprojection error", `${Number(r.reprojection_error).toFixed(3)} px`],
      ["group", "Build"],
      ["created at", when(r.created_at)],
      ["encoder", mono(r.encoder_id)],
      ["pipeline", r.pipeline_version],
      ["config hash", mono(r.config_hash)],
    ];
    const table = el("table", { class: "kv", id: "detail-table" });
    for (const [k, v] of rows) {
      if (k === "group") table.append(el("tr", { class: "group" }, el("th", { colspan: "2", text: v })));
      else table.append(el("tr", { dataset: { key: k } }, el("th", { text: k }), el("td", {}, v)));
    }
    panel.append(el("h2", { text: `${r.category} · ${shortId(r.id)}` }), big,
      el("label", { class: "toggle", for: "detail-points" }, cb, "draw contact points"), table);
  }

  // ------------------------------------------------------------------ rejects
  const rejFilter = { stage: null, reason: null };
  let rejLoads = 0;
  async function loadRejects() {
    const tab = $("#tab-rejects");
    const mine = ++rejLoads;
    tab.dataset.state = "loading"; // set before any await: a click that reloads shows at once
    try {
      await renderRejects(mine);
    } finally {
      if (mine === rejLoads) tab.dataset.state = "ready";
    }
  }
  async function renderRejects(mine) {
    const q = new URLSearchParams({ limit: 100 });
    if (rejFilter.stage) q.set("stage", rejFilter.stage);
    if (rejFilter.reason) q.set("reason", rejFilter.reason);
    const data = await apiJSON("/v1/memory/rejects?" + q);
    if (mine !== rejLoads) return; // a newer load (another filter) is on its way
    const badge = $("#rejects-badge");
    badge.textContent = data.total;
    badge.classList.toggle("hidden", !data.total);
    const max = Math.max(1, ...data.by_reason.map((r) => r.count), ...data.by_stage.map((r) => r.count));
    const bar = (n) => {
      const d = el("div", { class: "bar" });
      d.style.width = `${(100 * n / max).toFixed(1)}%`; // CSSOM: the page's CSP forbids style attributes
      return el("td", { class: "barcell" }, d);
    };
    const setFilter = (stage, reason) => {
      const same = rejFilter.stage === stage && rejFilter.reason === reason;
      rejFilter.stage = same ? null : stage;
      rejFilter.reason = same ? null : reason;
      loadRejects().catch(showError);
    };
    const st = clear($("#rej-stage"));
    st.append(el("tr", {}, el("th", { text: "stage" }), el("th", { text: "count" }), el("th", {})));
    for (const r of data.by_stage) {
      st.append(el("tr", { class: "click" + (rejFilter.stage === r.stage && !rejFilter.reason ? " active" : ""), onclick: () => setFilter(r.stage, null) },
        el("td", { text: r.stage }), el("td", { class: "num", text: r.count }), bar(r.count)));
    }
    const rs = clear($("#rej-reason"));
    rs.append(el("tr", {}, el("th", { text: "stage" }), el("th", { text: "reason" }), el("th", { text: "count" }), el("th", {})));
    for (const r of data.by_reason) {
      rs.append(el("tr", { class: "click" + (rejFilter.stage === r.stage && rejFilter.reason === r.reason ? " active" : ""), onclick: () => setFilter(r.stage, r.reason) },
        el("td", { text: r.stage }), el("td", { text: r.reason }), el("td", { class: "num", text: r.count }), bar(r.count)));
    }
    if (!data.total) {
      st.append(el("tr", {}, el("td", { colspan: "3", class: "muted", text: "nothing was rejected" })));
      rs.append(el("tr", {}, el("td", { colspan: "4", class: "muted", text: "nothing was rejected" })));
    }
    const f = $("#rej-filter");
    clear(f);
    if (rejFilter.stage) {
      f.append(`only ${rejFilter.stage}${rejFilter.reason ? " / " + rejFilter.reason : ""} · `,
        el("a", { href: "#", onclick: (ev) => { ev.preventDefault(); setFilter(rejFilter.stage, rejFilter.reason); }, text: "show all" }));
    } else {
      f.textContent = data.latest.length ? `the ${data.latest.length} most recent` : "";
    }
    const lt = clear($("#rej-latest"));
    lt.append(el("tr", {}, ...["when", "stage", "reason", "category", "source", "frame", "detail"].map((h) => el("th", { text: h }))));
    for (const r of data.latest) {
      lt.append(el("tr", {}, el("td", { class: "when", text: when(r.created_at) }), el("td", { text: r.stage }),
        el("td", { text: r.reason }), el("td", { text: r.category ?? "–" }), el("td", { class: "mono", text: r.source_uri }),
        el("td", { class: "num", text: r.frame ?? "–" }), el("td", { text: r.detail ?? "" })));
    }
    if (!data.latest.length) lt.append(el("tr", {}, el("td", { colspan: "7", class: "muted", text: "no rows" })));
  }

  // ------------------------------------------------------------------ playground
  const pg = {
    img: null, b64: null, name: null, box: null, drag: null, answer: null, heat: null,
    mapUnsupported: false, scale: 1, running: false,
  };
  const boxInputs = () => ["x1", "y1", "x2", "y2"].map((k) => $("#pg-" + k));

  function pgStatus(msg, isError) {
    const s = $("#pg-status");
    s.textContent = msg;
    s.className = "pg-status " + (isError ? "error" : "muted");
  }

  function bytesToB64(bytes) {
    let s = "";
    for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
    return btoa(s);
  }

  async function loadFile(file) {
    if (!file) return;
    const url = URL.createObjectURL(file);
    const img = new Image();
    try {
      await new Promise((ok, bad) => { img.onload = ok; img.onerror = () => bad(new Error("not an image the browser can read")); img.src = url; });
    } catch (e) {
      URL.revokeObjectURL(url);
      pgStatus(`${file.name}: ${e.message}`, true);
      return;
    }
    if (file.type === "image/png" || file.type === "image/jpeg") {
      pg.b64 = bytesToB64(new Uint8Array(await file.arrayBuffer()));
    } else { // another format the browser reads: send it as PNG
      const c = el("canvas", { width: img.naturalWidth, height: img.naturalHeight });
      c.getContext("2d").drawImage(img, 0, 0);
      pg.b64 = c.toDataURL("image/png").split(",")[1];
    }
    if (pg.img) URL.revokeObjectURL(pg.img.src);
    pg.img = img;
    pg.name = file.name;
    pg.answer = null;
    pg.heat = null;
    pg.box = null;
    for (const i of boxInputs()) { i.value = ""; i.max = String(i.id.endsWith("x1") || i.id.endsWith("x2") ? img.naturalWidth : img.naturalHeight); }
    $("#pg-empty").classList.add("hidden");
    pgStatus(`${file.name}: ${img.naturalWidth}×${img.naturalHeight} px. Drag on the image to draw the object's box.`);
    clearResult();
    drawCanvas();
  }

  function sizeCanvas() {
    const c = $("#pg-canvas");
    const wrap = $("#pg-canvas-wrap");
    if (!pg.img) return null;
    const w = pg.img.naturalWidth, h = pg.img.naturalHeight;
    const maxW = Math.max(200, wrap.clientWidth - 16), maxH = Math.max(240, Math.min(640, window.innerHeight - 330));
    const s = Math.min(maxW / w, maxH / h, 4);
    const cw = Math.max(1, Math.round(w * s)), ch = Math.max(1, Math.round(h * s));
    const dpr = window.devicePixelRatio || 1;
    if (c.width !== Math.round(cw * dpr) || c.height !== Math.round(ch * dpr)) {
      c.width = Math.round(cw * dpr);
      c.height = Math.round(ch * dpr);
    }
    c.style.width = cw + "px";
    c.style.height = ch + "px";
    pg.scale = s;
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr * s, 0, 0, dpr * s, 0, 0); // draw in image pixels
    return ctx;
  }

  function drawCanvas() {
    const ctx = sizeCanvas();
    const c = $("#pg-canvas");
    if (!ctx) return;
    const lw = 1 / pg.scale; // one CSS pixel in image pixels
    ctx.imageSmoothingEnabled = pg.scale < 1;
    ctx.drawImage(pg.img, 0, 0);
    const a = pg.answer;
    if (a && pg.heat) {
      const [x1, y1, x2, y2] = a.crop_box;
      ctx.save();
      ctx.globalAlpha = Number($("#pg-alpha").value) / 100;
      ctx.imageSmoothingEnabled = true;
      ctx.drawImage(pg.heat, x1, y1, x2 - x1, y2 - y1);
      ctx.restore();
    }
    if (a) {
      const [x1, y1, x2, y2] = a.crop_box;
      ctx.save();
      ctx.setLineDash([6 * lw, 4 * lw]);
      ctx.strokeStyle = "#f2c14e";
      ctx.lineWidth = 2 * lw;
      ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
      ctx.restore();
    }
    const b = pg.drag ? pg.drag.box : pg.box;
    if (b) {
      ctx.save();
      ctx.fillStyle = "rgba(47,111,237,0.10)";
      ctx.fillRect(b[0], b[1], b[2] - b[0], b[3] - b[1]);
      ctx.strokeStyle = "#2f6fed";
      ctx.lineWidth = 2 * lw;
      ctx.strokeRect(b[0], b[1], b[2] - b[0], b[3] - b[1]);
      ctx.restore();
    }
    if (a) {
      const best = a.memories[a.chosen];
      if (best && best.mapped_points) {
        for (const [x, y] of best.mapped_points) {
          ctx.beginPath();
          ctx.arc(x, y, 2.5 * lw, 0, 2 * Math.PI);
          ctx.fillStyle = "rgba(255,255,255,0.9)";
          ctx.fill();
        }
      }
      const [px, py] = a.point;
      ctx.save();
      ctx.lineWidth = 2 * lw;
      ctx.strokeStyle = "#000";
      ctx.beginPath(); ctx.arc(px, py, 11 * lw, 0, 2 * Math.PI); ctx.stroke();
      ctx.strokeStyle = "#fff";
      ctx.beginPath(); ctx.arc(px, py, 9 * lw, 0, 2 * Math.PI); ctx.stroke();
      ctx.beginPath();
      for (const [dx, dy] of [[1, 0], [-1, 0], [0, 1], [0, -1]]) {
        ctx.moveTo(px + dx * 13 * lw, py + dy * 13 * lw);
        ctx.lineTo(px + dx * 20 * lw, py + dy * 20 * lw);
      }
      ctx.strokeStyle = "#fff"; ctx.lineWidth = 3 * lw; ctx.stroke();
      ctx.strokeStyle = "#ff2bd6"; ctx.lineWidth = 1.5 * lw; ctx.stroke();
      ctx.beginPath(); ctx.arc(px, py, 5 * lw, 0, 2 * Math.PI);
      ctx.fillStyle = "#ff2bd6"; ctx.fill();
      ctx.restore();
    }
    c.dataset.point = a ? a.point.join(",") : "";
    c.dataset.heatmap = a ? (pg.heat ? "shown" : "absent") : "";
    c.dataset.scale = String(pg.scale);
  }

  function toImage(ev) {
    const r = $("#pg-canvas").getBoundingClientRect();
    const x = (ev.clientX - r.left) / pg.scale, y = (ev.clientY - r.top) / pg.scale;
    return [Math.min(Math.max(x, 0), pg.img.naturalWidth), Math.min(Math.max(y, 0), pg.img.naturalHeight)];
  }
  const norm = (a, b) => [Math.min(a[0], b[0]), Math.min(a[1], b[1]), Math.max(a[0], b[0]), Math.max(a[1], b[1])].map(Math.round);

  function initPlayground() {
    const c = $("#pg-canvas");
    $("#pg-file").addEventListener("change", (ev) => loadFile(ev.target.files[0]).catch((e) => pgStatus(e.message, true)));
    c.addEventListener("mousedown", (ev) => {
      if (!pg.img || ev.button !== 0) return;
      ev.preventDefault();
      const p = toImage(ev);
      pg.drag = { start: p, box: norm(p, p) };
    });
    window.addEventListener("mousemove", (ev) => {
      if (!pg.drag) return;
      pg.drag.box = norm(pg.drag.start, toImage(ev));
      drawCanvas();
    });
    window.addEventListener("mouseup", (ev) => {
      if (!pg.drag) return;
      const b = norm(pg.drag.start, toImage(ev));
      pg.drag = null;
      if (b[2] - b[0] >= 3 && b[3] - b[1] >= 3) setBox(b);
      drawCanvas();
    });
    for (const i of boxInputs()) {
      i.addEventListener("input", () => {
        const v = boxInputs().map((x) => x.value.trim() === "" ? NaN : Number(x.value));
        pg.box = v.every(Number.isFinite) ? norm([v[0], v[1]], [v[2], v[3]]) : null;
        drawCanvas();
      });
    }
    $("#pg-alpha").addEventListener("input", drawCanvas);
    $("#pg-form").addEventListener("submit", (ev) => { ev.preventDefault(); runQuery(); });
    window.addEventListener("resize", () => { if (!$("#tab-playground").classList.contains("hidden")) drawCanvas(); });
  }

  function setBox(b) {
    pg.box = b;
    boxInputs().forEach((inp, i) => { inp.value = String(b[i]); });
    pgStatus(`box [${b.join(", ")}]: now run the query.`);
  }

  async function runQuery() {
    if (pg.running) return;
    if (!pg.img) { pgStatus("Choose an image first.", true); return; }
    const b = pg.box;
    if (!b || b[2] - b[0] < 2 || b[3] - b[1] < 2) { pgStatus("Draw the object's box first (drag on the image, or type x1 y1 x2 y2).", true); return; }
    const body = { image: pg.b64, box: b };
    const cat = $("#pg-category").value.trim();
    if (cat) body.category = cat;
    const k = $("#pg-k").value.trim();
    if (k) {
      const kn = Number(k);
      if (!Number.isInteger(kn) || kn < 1) { pgStatus("k must be a whole number >= 1.", true); return; }
      body.k = kn;
    }
    pg.running = true;
    const btn = $("#pg-run");
    btn.disabled = true;
    const t0 = performance.now();
    pgStatus("Querying…");
    try {
      let answer;
      try {
        answer = await postAffordance(body, !pg.mapUnsupported);
      } catch (e) {
        // a server without heat maps refuses the unknown field: ask again without it
        if (e.status === 422 && e.code === "unknown_field" && /return_map/.test(e.message)) {
          pg.mapUnsupported = true;
          answer = await postAffordance(body, false);
        } else throw e;
      }
      pg.answer = answer;
      pg.heat = null;
      if (answer.similarity_map_png) {
        const heat = new Image();
        await new Promise((ok, bad) => { heat.onload = ok; heat.onerror = () => bad(new Error("the heat map PNG cannot be read")); heat.src = "data:image/png;base64," + answer.similarity_map_png; });
        pg.heat = heat;
      }
      drawCanvas();
      renderAnswer(answer);
      pgStatus(`Answer in ${((performance.now() - t0) / 1000).toFixed(2)} s.`);
    } catch (e) {
      pgStatus(e.status === 401 ? "The server needs an access token: enter it at the top right." : `Query failed: ${e.message}${e.code ? " (" + e.code + ")" : ""}`, true);
    } finally {
      pg.running = false;
      btn.disabled = false;
    }
  }

  async function postAffordance(body, withMap) {
    const payload = withMap ? { ...body, return_map: true } : body;
    return apiJSON("/v1/affordance", {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(payload),
    });
  }

  function clearResult() {
    clear($("#pg-result")).append(el("h2", { text: "Answer" }), el("div", { class: "placeholder", text: "Run a query to see where to grasp." }));
    clear($("#pg-memories")).append(el("div", { class: "placeholder", text: "none yet" }));
    releaseBlobs("pg");
  }

  function renderAnswer(a) {
    const res = clear($("#pg-result"));
    const best = a.memories[a.chosen] || {};
    const t = a.timings_s || {};
    const rows = [
      ["similarity", fmt(a.similarity, 3)],
      ["memory used", `${best.category} · ${shortId(a.chosen_id)}`],
      ["retrieved", a.seen ? `within "${a.category}" (seen category)` : "across all categories (unseen)"],
      ["box", `[${a.box.map((v) => fmt(v, 0)).join(", ")}]`],
      ["crop taken", `[${a.crop_box.join(", ")}]`],
      ["k", a.k],
      ["encoder", el("span", { class: "mono", text: a.encoder_id })],
      ["correspondence", el("span", { class: "mono", text: a.backend_id })],
      ["time", t.total !== undefined ? `${fmt(t.total, 3)} s (request ${fmt(t.request, 3)} s)` : "–"],
    ];
    const table = el("table", { class: "kv" });
    for (const [k, v] of rows) table.append(el("tr", {}, el("th", { text: k }), el("td", {}, v)));
    res.append(el("h2", { text: "Answer" }),
      el("div", { class: "muted", text: "grasp here (image px)" }),
      el("div", { class: "big-point", id: "pg-point", text: `(${a.point.map((v) => v.toFixed(1)).join(", ")})` }),
      el("div", {}, el("span", { class: "tag " + (a.seen ? "seen" : "unseen"), text: a.seen ? "seen category" : "unseen category" })),
      table,
      el("div", { class: "note", id: "pg-heat-note", text: pg.heat
        ? "The heat map is the chosen memory's similarity over the crop taken."
        : (pg.mapUnsupported ? "This server does not return similarity heat maps (return_map)." : "The answer carried no heat map.") }));
    const grid = clear($("#pg-memories"));
    releaseBlobs("pg");
    a.memories.forEach((m, i) => {
      const chosen = i === a.chosen;
      grid.append(el("figure", {
        class: "card" + (chosen ? " chosen" : ""), dataset: { id: m.id, chosen: chosen ? "1" : "0" }, title: "open in the memory browser: " + m.source_uri,
        onclick: () => openRecord(m.id),
      },
      el("div", { class: "thumb" }, cropImg(m.id, "pg", "size=192")),
      el("figcaption", {},
        el("div", {}, el("span", { class: "tag", text: "#" + (i + 1) }),
          chosen ? el("span", { class: "tag chosen", text: "chosen" }) : null,
          el("span", { class: "tag", text: m.category })),
        el("div", { class: "sub", text: `retrieval ${fmt(m.retrieval_similarity, 3)}` }),
        el("div", { class: "sub", text: `correspondence ${fmt(m.correspondence_similarity, 3)}` }),
        el("div", { class: "id", text: shortId(m.id) }))));
    });
  }

  async function openRecord(id) {
    try {
      const r = await apiJSON(`/v1/memory/records/${encodeURIComponent(id)}`);
      showTab("memories");
      if (state.category !== r.category) { state.selected = r.id; await selectCategory(r.category, true); }
      showDetail(r);
    } catch (e) { showError(e); }
  }

  // ------------------------------------------------------------------ start
  async function loadAll() {
    await Promise.all([
      loadSummary(),
      loadCategories().catch(showError),
      loadRejects().catch(() => {}), // its tab shows errors when opened; here only the badge
    ]);
    document.body.dataset.loaded = "1";
  }

  document.addEventListener("DOMContentLoaded", () => {
    initToken();
    initTabs();
    initPlayground();
    $("#more").addEventListener("click", () => loadPage().catch(showError));
    loadAll();
  });
})();
