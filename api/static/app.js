// swarmtrack live dashboard: no dependencies. Reads the SSE stream /api/v1/stream with the
// bearer token (from ?token=..., kept in sessionStorage, or asked once), draws the top view and
// exposes what it drew in canvas.dataset.drawn and window.swarmtrackDrawn (for tests).
"use strict";
(function () {
  const COLORS = ["#d69e2e", "#38a169", "#805ad5", "#dd6b20", "#3182ce", "#e53e3e"];
  const params = new URLSearchParams(location.search);
  if (params.get("token")) {
    sessionStorage.setItem("swarmtrack-token", params.get("token"));
    params.delete("token");
    const q = params.toString();
    history.replaceState(null, "", location.pathname + (q ? "?" + q : ""));
  }
  let token = sessionStorage.getItem("swarmtrack-token");
  if (!token) {
    token = window.prompt("swarmtrack API token") || "";
    sessionStorage.setItem("swarmtrack-token", token);
  }
  const $ = (id) => document.getElementById(id);
  const canvas = $("top"), ctx = canvas.getContext("2d");
  let state = null, trail = [], truthTrail = [], frames = 0;

  function api(method, path, body) {
    const opts = { method, headers: { Authorization: "Bearer " + token } };
    if (body !== undefined) { opts.headers["Content-Type"] = "application/json"; opts.body = JSON.stringify(body); }
    return fetch("/api/v1" + path, opts).then(async (r) => {
      const data = r.status === 204 ? null : await r.json().catch(() => null);
      if (!r.ok) {
        const d = data && data.detail;
        throw new Error(r.status + ": " + (Array.isArray(d) ? d.map((e) => e.loc.join(".") + ": " + e.msg).join("; ") : d));
      }
      return data;
    });
  }
  function say(text) { $("message").textContent = text; }

  async function stream() {
    for (;;) {
      try {
        const r = await fetch("/api/v1/stream?rate_hz=10", { headers: { Authorization: "Bearer " + token } });
        if (r.status === 401) {
          $("conn").textContent = "bad token"; $("conn").className = "badge bad";
          sessionStorage.removeItem("swarmtrack-token");
          return;
        }
        $("conn").textContent = "live"; $("conn").className = "badge ok";
        const reader = r.body.getReader(), dec = new TextDecoder();
        let buf = "";
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buf += dec.decode(value, { stream: true });
          let cut;
          while ((cut = buf.indexOf("\n\n")) >= 0) {
            const block = buf.slice(0, cut); buf = buf.slice(cut + 2);
            const data = block.split("\n").filter((l) => l.startsWith("data: ")).map((l) => l.slice(6)).join("\n");
            if (data) onState(JSON.parse(data));
          }
        }
      } catch (e) { /* reconnect below */ }
      $("conn").textContent = "reconnecting"; $("conn").className = "badge bad";
      await new Promise((res) => setTimeout(res, 1000));
    }
  }

  function onState(s) {
    state = s;
    const t = s.target;
    if (t && t.state) {
      const last = trail[trail.length - 1];
      if (!last || last.t !== t.t_s) trail.push({ t: t.t_s, x: t.state.x_m, y: t.state.y_m });
      if (trail.length > 600) trail.shift();
    }
    if (t && t.truth) {
      const last = truthTrail[truthTrail.length - 1];
      if (!last || last.t !== t.truth.t_s) truthTrail.push({ t: t.truth.t_s, x: t.truth.x_m, y: t.truth.y_m });
      if (truthTrail.length > 600) truthTrail.shift();
    }
    draw(); panels();
  }

  function view() {
    const pts = [];
    const t = state.target;
    if (t && t.state) pts.push([t.state.x_m, t.state.y_m]);
    for (const v of state.vehicles) if (v.position) pts.push([v.position.enu_m[0], v.position.enu_m[1]]);
    if (!pts.length) pts.push([0, 0]);
    const cx = pts.reduce((a, p) => a + p[0], 0) / pts.length, cy = pts.reduce((a, p) => a + p[1], 0) / pts.length;
    let span = 300;
    for (const p of pts) span = Math.max(span, 2.6 * Math.abs(p[0] - cx), 2.6 * Math.abs(p[1] - cy));
    const scale = Math.min(canvas.width, canvas.height) / span;  // px per m
    return { cx, cy, scale, X: (x) => canvas.width / 2 + (x - cx) * scale, Y: (y) => canvas.height / 2 - (y - cy) * scale };
  }

  function draw() {
    const w = canvas.width, h = canvas.height, v = view();
    ctx.clearRect(0, 0, w, h);
    const drawn = { t_s: null, vehicles: [], target: null, truth: null, obstacles: [],
      mission_state: state.mission ? state.mission.state : null, scale_px_per_m: v.scale, frames: ++frames };
    // grid, 100 m
    ctx.strokeStyle = "#eef"; ctx.lineWidth = 1;
    const step = v.scale * 100 < 20 ? 1000 : 100;
    for (let gx = Math.floor((v.cx - w / 2 / v.scale) / step) * step; v.X(gx) < w; gx += step) { ctx.beginPath(); ctx.moveTo(v.X(gx), 0); ctx.lineTo(v.X(gx), h); ctx.stroke(); }
    for (let gy = Math.floor((v.cy - h / 2 / v.scale) / step) * step; v.Y(gy) > 0; gy += step) { ctx.beginPath(); ctx.moveTo(0, v.Y(gy)); ctx.lineTo(w, v.Y(gy)); ctx.stroke(); }
    $("scale").textContent = "grid " + step + " m";
    for (const o of state.obstacles) {
      ctx.fillStyle = "rgba(90,90,100,.35)"; ctx.beginPath();
      ctx.arc(v.X(o.center_xy_m[0]), v.Y(o.center_xy_m[1]), o.radius_m * v.scale, 0, 2 * Math.PI); ctx.fill();
      drawn.obstacles.push({ id: o.id, x_m: o.center_xy_m[0], y_m: o.center_xy_m[1], radius_m: o.radius_m });
    }
    // trails
    const line = (pts, color) => { if (pts.length < 2) return; ctx.strokeStyle = color; ctx.lineWidth = 1.5; ctx.beginPath();
      pts.forEach((p, i) => (i ? ctx.lineTo(v.X(p.x), v.Y(p.y)) : ctx.moveTo(v.X(p.x), v.Y(p.y)))); ctx.stroke(); };
    line(truthTrail, "rgba(197,48,48,.5)"); line(trail, "rgba(43,108,176,.6)");
    const sc = state.scenario || { hfov_rad: Math.PI / 3, mount_yaw_rad: Math.PI / 2 };
    const t = state.target;
    state.vehicles.forEach((veh, k) => {
      if (!veh.position) return;
      const x = veh.position.enu_m[0], y = veh.position.enu_m[1], yaw = veh.yaw_rad || 0;
      const color = COLORS[(veh.system_id - 1) % COLORS.length];
      // radar FOV wedge: boresight mount_yaw left of the nose (CCW), half-angle hfov/2
      const bore = yaw + sc.mount_yaw_rad, half = sc.hfov_rad / 2;
      let reach = 150;
      if (t && t.state) reach = Math.max(60, 1.4 * Math.hypot(t.state.x_m - x, t.state.y_m - y));
      ctx.fillStyle = veh.in_formation ? "rgba(49,130,206,.10)" : "rgba(160,160,160,.10)";
      ctx.beginPath(); ctx.moveTo(v.X(x), v.Y(y));
      // canvas angles are clockwise (y down): negate the ENU angle
      ctx.arc(v.X(x), v.Y(y), reach * v.scale, -(bore + half), -(bore - half)); ctx.closePath(); ctx.fill();
      if (veh.reference_enu_m) {
        const rx = veh.reference_enu_m[0], ry = veh.reference_enu_m[1];
        ctx.strokeStyle = color; ctx.setLineDash([3, 3]); ctx.beginPath(); ctx.moveTo(v.X(x), v.Y(y)); ctx.lineTo(v.X(rx), v.Y(ry)); ctx.stroke(); ctx.setLineDash([]);
        ctx.beginPath(); ctx.arc(v.X(rx), v.Y(ry), 5, 0, 2 * Math.PI); ctx.stroke();
      }
      ctx.save(); ctx.translate(v.X(x), v.Y(y)); ctx.rotate(-yaw);
      ctx.fillStyle = color; ctx.beginPath(); ctx.moveTo(10, 0); ctx.lineTo(-7, 6); ctx.lineTo(-7, -6); ctx.closePath(); ctx.fill();
      ctx.restore();
      ctx.fillStyle = "#222"; ctx.fillText(String(veh.system_id), v.X(x) + 9, v.Y(y) - 9);
      drawn.vehicles.push({ system_id: veh.system_id, x_m: x, y_m: y, yaw_rad: yaw, fov_boresight_rad: bore,
        fov_half_rad: half, px: [v.X(x), v.Y(y)], in_formation: veh.in_formation });
      drawn.t_s = veh.t_s;
    });
    if (t && t.state) {
      const x = t.state.x_m, y = t.state.y_m;
      if (t.ellipse95) {
        ctx.strokeStyle = "#2b6cb0"; ctx.lineWidth = 1.5; ctx.beginPath();
        ctx.ellipse(v.X(x), v.Y(y), Math.max(1, t.ellipse95.semi_major_m * v.scale), Math.max(1, t.ellipse95.semi_minor_m * v.scale), -t.ellipse95.angle_rad, 0, 2 * Math.PI);
        ctx.stroke();
      }
      ctx.fillStyle = t.lost ? "#a0aec0" : "#2b6cb0"; ctx.beginPath(); ctx.arc(v.X(x), v.Y(y), 4, 0, 2 * Math.PI); ctx.fill();
      drawn.target = { x_m: x, y_m: y, t_s: t.t_s, ellipse95: t.ellipse95 };
    }
    if (t && t.truth) {
      const x = v.X(t.truth.x_m), y = v.Y(t.truth.y_m);
      ctx.strokeStyle = "#c53030"; ctx.lineWidth = 2; ctx.beginPath();
      ctx.moveTo(x - 5, y - 5); ctx.lineTo(x + 5, y + 5); ctx.moveTo(x + 5, y - 5); ctx.lineTo(x - 5, y + 5); ctx.stroke();
      drawn.truth = { x_m: t.truth.x_m, y_m: t.truth.y_m };
    }
    canvas.dataset.drawn = JSON.stringify(drawn);
    window.swarmtrackDrawn = drawn;
  }

  const fmt = (x, d = 2) => (x === null || x === undefined ? "–" : typeof x === "number" ? x.toFixed(d) : String(x));
  function dl(id, rows) { $(id).innerHTML = rows.map(([k, v]) => "<dt>" + k + "</dt><dd>" + v + "</dd>").join(""); }

  function panels() {
    const m = state.mission;
    $("mission-id").textContent = m ? m.id : "–";
    $("mission-name").textContent = m ? m.name : "";
    // a running mission that is not tracking, and an ended one that did not complete, say so
    const tracking = state.target && state.target.phase === "track";
    const shown = !m ? "" : m.outcome ? m.outcome : (m.state === "running" && !tracking ? "degraded" : m.state);
    $("mission-state").textContent = !m ? "–" : m.outcome && m.outcome !== m.state ? m.state + " (" + m.outcome + ")" :
      shown === "degraded" ? "running (" + (state.target ? state.target.phase : "target not tracked") + ")" : m.state;
    $("mission-state").dataset.state = shown;
    $("mission-time").textContent = m && m.mission_time_s !== null ? fmt(m.mission_time_s, 1) + " / " + fmt(m.duration_s, 0) + " s" : "";
    const acts = m ? m.actions : [];
    const created = state.missions.filter((x) => x.state === "created");
    $("btn-start").disabled = !(created.length || (m && ["done", "aborted", "failed"].includes(m.state)));
    $("btn-pause").disabled = !acts.includes("pause");
    $("btn-resume").disabled = !acts.includes("resume");
    $("btn-abort").disabled = !acts.includes("abort");
    const tb = $("vehicles").querySelector("tbody");
    tb.innerHTML = state.vehicles.map((v) => {
      const l = v.link || {};
      const sxy = v.covariance ? Math.sqrt(Math.max(0, v.covariance[0][0] + v.covariance[1][1])) : null;
      return "<tr data-system-id='" + v.system_id + "'><td>" + v.system_id + "</td><td>" + v.mode + "</td><td>" + fmt(v.armed) +
        "</td><td>" + (v.stale ? "stale (" + fmt(v.silent_s, 1) + " s)" : (v.in_formation ? "yes" : "no")) + "</td><td>" + fmt(l.heartbeat_age_s, 2) + "</td><td>" + fmt(l.loss_fraction, 3) +
        "</td><td>" + (l.rtt_smoothed_s === null || l.rtt_smoothed_s === undefined ? "–" : (1e3 * l.rtt_smoothed_s).toFixed(1)) + "</td><td>" + fmt(sxy, 2) + "</td></tr>";
    }).join("");
    const f = state.formation;
    dl("formation", f ? [["mode", f.mode], ["α (rad)", fmt(f.alpha_rad, 4)], ["R (m)", fmt(f.range_m, 1)],
      ["δ (rad)", fmt(f.rotation_rad, 4)], ["log det FIM", fmt(f.fim_logdet, 2)],
      ["feasible", f.feasible === false ? "NO: " + f.violations.join(", ") + (f.fallback ? " (flying the last feasible)" : "") : fmt(f.feasible)],
      ["members", f.members.join(", ")]] : []);
    const t = state.target;
    dl("target", t && t.state ? [["x, y (m)", fmt(t.state.x_m, 1) + ", " + fmt(t.state.y_m, 1)], ["V (m/s)", fmt(t.state.speed_mps, 2)],
      ["heading (rad)", fmt(t.state.heading_rad, 3)], ["95 % ellipse (m)", t.ellipse95 ? fmt(t.ellipse95.semi_major_m, 2) + " × " + fmt(t.ellipse95.semi_minor_m, 2) : "–"],
      ["phase", t.phase], ["lost", fmt(t.lost)], ["error vs truth (m)", t.truth ? fmt(Math.hypot(t.state.x_m - t.truth.x_m, t.state.y_m - t.truth.y_m), 2) : "–"]] : [["tracking", "no"], ["phase", t ? t.phase : "–"]]);
  }

  async function metricsLoop() {
    for (;;) {
      const m = state && state.mission;
      if (m) {
        try {
          const r = await api("GET", "/missions/" + m.id + "/metrics");
          const x = r.metrics;
          dl("metrics", [["estimation RMS (m)", fmt(x.estimation_error_rms_m)], ["estimation max (m)", fmt(x.estimation_error_max_m)],
            ["tracking RMS (m)", fmt(x.tracking_error_rms_m)], ["HFOV visible", fmt(x.hfov_visible_fraction, 3)],
            ["control steps", fmt(x.control_steps, 0)], ["solve median (ms)", fmt(x.solve_time_median_ms)]]);
        } catch (e) { /* shown on the next success */ }
      }
      await new Promise((res) => setTimeout(res, 2000));
    }
  }

  async function act(action) {
    const m = state && state.mission;
    try {
      if (action === "start") {
        const created = state.missions.filter((x) => x.state === "created");
        let id = created.length ? created[created.length - 1].id : null;
        if (id === null) id = (await api("POST", "/missions", { scenario_name: state.scenario ? state.scenario.name : "paper" })).id;
        await api("POST", "/missions/" + id + "/start");
      } else if (m) {
        await api("POST", "/missions/" + m.id + "/" + action);
      }
      say(action + " sent");
    } catch (e) { say(e.message); }
  }
  for (const a of ["start", "pause", "resume", "abort"]) $("btn-" + a).addEventListener("click", () => act(a));
  stream(); metricsLoop();
})();
