/* UMCA operator console: the page.
 *
 * One WebSocket to the console server brings every vehicle's retained status and plan, the events
 * on the broker, the agents' replies and errors (see ground/console/hub.py for the messages). The
 * page draws them on a Leaflet map and sends operator events back as {op: "send", vehicle, event};
 * the server adds the envelope (v, a fresh id, t) and publishes it. Nothing here judges an event:
 * the agent does, and its reply is shown beside the event.
 *
 * Coordinates: each vehicle's positions are local metres (x east, y north) about its mission's
 * origin. With the default metric grid (CRS.Simple, 1 map unit = 1 m) the map's frame is the
 * origin of the first vehicle seen, and other vehicles are shifted by their origin's offset; with
 * --tiles the map is Web Mercator and local metres are converted through each vehicle's origin.
 *
 * Every string from the broker reaches the page through textContent, never as HTML, and every value
 * through a coercion by type (str, num, arr, obj): a field holding an object where a string belongs
 * (even one whose toString is not a function) shows as "–", never throws. Ids are kept in Maps and
 * Sets, never as keys of a plain object ("constructor", "__proto__" are ids like any other). Each
 * vehicle and each log entry is drawn on its own: one the page cannot read is shown as unreadable,
 * and the rest draws.
 */
"use strict";

(() => {
  const COLOURS = ["#1d5fbf", "#d9480f", "#2b8a3e", "#7048e8", "#c2255c", "#0b7285", "#e67700", "#5c940d"];
  const TRACK_POINTS = 5000;          // per vehicle; older points are dropped
  const LOG_ROWS = 500;
  const REPLY_WAIT_S = 30;             // how long the action box waits for a reply before it says so
  const WGS84_A = 6378137.0, WGS84_E2 = 6.69437999014e-3;

  const state = {
    config: null, socket: null, connected: false, brokerConnected: false,
    vehicles: new Map(),              // id -> vehicle record
    selected: null, mode: null,       // mode: "zone" | "target" | null
    draft: [], draftLayer: null, pendingTarget: null,
    requests: new Map(),              // page request id -> {vehicle, summary}
    eventRows: new Map(),             // event id -> log row element
    replies: new Map(),               // event id -> reply page message (a reply may beat its event)
    frame: null,                      // {lat, lon}: the grid's origin
    fitted: new Set(), seq: 0,
  };
  let map = null;

  // --- small DOM helpers --------------------------------------------------------------------------

  const $ = (sel) => document.querySelector(sel);
  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs || {})) {
      if (value === undefined || value === null) continue;
      if (key === "class") node.className = value;
      else if (key === "style") node.style.cssText = value;
      else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
      else node.setAttribute(key, str(value, ""));
    }
    for (const child of children) {
      if (child === undefined || child === null) continue;
      node.append(child instanceof Node ? child : document.createTextNode(str(child)));
    }
    return node;
  }
  // A value shown as text: strings as they are, finite numbers and booleans written out, anything
  // else "–" (an object from the broker may carry a "toString" that is no function).
  function str(x, missing = "–") {
    if (typeof x === "string") return x;
    if ((typeof x === "number" && Number.isFinite(x)) || typeof x === "boolean") return String(x);
    return missing;
  }
  const num = (x) => (typeof x === "number" && Number.isFinite(x) ? x : null);
  // Own entries of a broker object, as a Map (no prototype: "constructor" is just an id).
  const entries = (x) => new Map(Object.entries(obj(x)).map(([k, v]) => [k, v]));
  // Broker data is shown, never trusted: whatever a field holds, the page takes lists, objects and
  // points only where they are lists, objects and points.
  const arr = (x) => (Array.isArray(x) ? x : []);
  const obj = (x) => (x && typeof x === "object" && !Array.isArray(x) ? x : {});
  const MAX_METRES = 1e7;              // local metres beyond this are on no map (and would stall the grid)
  const isPoint = (p) => Array.isArray(p) && p.length >= 2 && [p[0], p[1]].every((c) => Number.isFinite(c)
    && Math.abs(c) <= MAX_METRES);
  const fmt = (v, digits = 0) => (typeof v === "number" && isFinite(v) ? v.toFixed(digits) : "–");
  const clock = (t) => (num(t) !== null && Math.abs(t) < 1e13 ? new Date(t * 1000).toTimeString().slice(0, 8) : "");

  // --- geodesy: local metres <-> lat/lon about an origin (WGS84 radii of curvature) ---------------

  function radii(latDeg) {
    const s = Math.sin(latDeg * Math.PI / 180), w = 1 - WGS84_E2 * s * s;
    return { m: WGS84_A * (1 - WGS84_E2) / Math.pow(w, 1.5), n: WGS84_A / Math.sqrt(w) };
  }
  function toGeo(origin, x, y) {
    const r = radii(origin.lat);
    return { lat: origin.lat + (y / r.m) * 180 / Math.PI,
             lon: origin.lon + (x / (r.n * Math.cos(origin.lat * Math.PI / 180))) * 180 / Math.PI };
  }
  function toLocal(origin, lat, lon) {
    const r = radii(origin.lat);
    return [(lon - origin.lon) * Math.PI / 180 * r.n * Math.cos(origin.lat * Math.PI / 180),
            (lat - origin.lat) * Math.PI / 180 * r.m];
  }

  // --- the map ------------------------------------------------------------------------------------

  function createMap(config) {
    if (config.tiles) {
      map = L.map("map", { doubleClickZoom: false }).setView([47.3977, 8.5456], 16);
      L.tileLayer(config.tiles, { maxZoom: 21, attribution: config.tiles_attribution || "" }).addTo(map);
    } else {
      map = L.map("map", { crs: L.CRS.Simple, minZoom: -6, maxZoom: 6, zoomSnap: 0.25, doubleClickZoom: false,
                           attributionControl: false, zoomControl: false }).setView([150, 150], 0);
      L.control.zoom({ position: "topright" }).addTo(map);
      metricGrid().addTo(map);
      gridLabels();
    }
    // CRS.Simple's distance is Euclidean in map units = metres, so the scale bar is right there too.
    L.control.scale({ imperial: false, maxWidth: 160 }).addTo(map);
    map.on("click", onMapClick);
    map.on("dblclick", () => { if (state.mode === "zone" && state.draft.length >= 3) finishZone(); });
    map.on("zoomend", refreshMargins);
  }

  // A local metric grid: lines every 10/20/50/100/... m, so that about 80-200 px lie between them.
  function metricGrid() {
    const Grid = L.GridLayer.extend({
      createTile(coords) {
        const tile = document.createElement("canvas");
        const size = this.getTileSize();
        tile.width = size.x; tile.height = size.y;
        const ctx = tile.getContext("2d");
        const scale = Math.pow(2, coords.z);               // px per metre in CRS.Simple
        const step = gridStep(scale);
        const nw = map.unproject([coords.x * size.x, coords.y * size.y], coords.z);
        const se = map.unproject([(coords.x + 1) * size.x, (coords.y + 1) * size.y], coords.z);
        const x0 = Math.ceil(nw.lng / step) * step, y0 = Math.ceil(se.lat / step) * step;
        for (let k = 0, x = x0; x <= se.lng && k < 64; k++, x = x0 + k * step) {  // k: never an endless loop
          const px = Math.round((x - nw.lng) * scale) + 0.5;
          ctx.strokeStyle = x === 0 ? "#9aa5b1" : (x % (step * 5) === 0 ? "#d3d9df" : "#eaedf0");
          ctx.beginPath(); ctx.moveTo(px, 0); ctx.lineTo(px, size.y); ctx.stroke();
        }
        for (let k = 0, y = y0; y <= nw.lat && k < 64; k++, y = y0 + k * step) {
          const py = Math.round((nw.lat - y) * scale) + 0.5;
          ctx.strokeStyle = y === 0 ? "#9aa5b1" : (y % (step * 5) === 0 ? "#d3d9df" : "#eaedf0");
          ctx.beginPath(); ctx.moveTo(0, py); ctx.lineTo(size.x, py); ctx.stroke();
        }
        return tile;
      },
    });
    return new Grid({ tileSize: 256, minZoom: -6, maxZoom: 6 });
  }

  // The grid's labels, along the top and left edges of the view (metres in the map's frame).
  function gridLabels() {
    const canvas = el("canvas", { class: "grid-labels" });
    map.getContainer().append(canvas);
    const draw = () => {
      const size = map.getSize();
      canvas.width = size.x; canvas.height = size.y;
      const ctx = canvas.getContext("2d");
      const scale = Math.pow(2, map.getZoom());
      let step = gridStep(scale);
      for (let k = 0; step * scale < 70 && k < 40; k++) step *= step.toString()[0] === "2" ? 2.5 : 2;
      const nw = map.containerPointToLatLng([0, 0]), se = map.containerPointToLatLng([size.x, size.y]);
      ctx.font = "10px system-ui, sans-serif";
      ctx.fillStyle = "#7b8794";
      const x0 = Math.ceil(nw.lng / step) * step, y0 = Math.ceil(se.lat / step) * step;
      for (let k = 0, x = x0; x <= se.lng && k < 64; k++, x = x0 + k * step) {
        ctx.fillText(`${x} m`, map.latLngToContainerPoint([nw.lat, x]).x + 3, 11);
      }
      for (let k = 0, y = y0; y <= nw.lat && k < 64; k++, y = y0 + k * step) {
        if (map.latLngToContainerPoint([y, nw.lng]).y > 16) ctx.fillText(`${y} m`, 3, map.latLngToContainerPoint([y, nw.lng]).y - 3);
      }
    };
    map.on("move zoom resize", draw);
    draw();
  }
  function gridStep(pxPerMetre) {
    for (const step of [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000]) {
      if (step * pxPerMetre >= 40) return step;
    }
    return 20000;
  }

  function origin(v) {
    const m = v.plan && v.plan.map;
    if (m && m.origin && Math.abs(m.origin.lat) <= 90 && Math.abs(m.origin.lon) <= 180) return m.origin;
    const p = obj(v.status && v.status.position);
    if (Math.abs(p.lat) <= 90 && Math.abs(p.lon) <= 180 && isPoint([p.x_m, p.y_m])) {
      // No plan yet: the status's lat/lon and local x/y together give the frame.
      const r = radii(p.lat);
      return { lat: p.lat - (p.y_m / r.m) * 180 / Math.PI,
               lon: p.lon - (p.x_m / (r.n * Math.cos(p.lat * Math.PI / 180))) * 180 / Math.PI };
    }
    return null;
  }
  function offset(v) {
    const o = origin(v);
    if (!o) return [0, 0];
    if (!state.frame) state.frame = { lat: o.lat, lon: o.lon };
    return toLocal(state.frame, o.lat, o.lon);
  }
  function toMap(v, point) {
    const [x, y] = point;
    if (state.config.tiles) {
      const o = origin(v) || { lat: 0, lon: 0 };
      const g = toGeo(o, x, y);
      return L.latLng(g.lat, g.lon);
    }
    const [dx, dy] = offset(v);
    return L.latLng(y + dy, x + dx);
  }
  function fromMap(v, latlng) {
    if (state.config.tiles) {
      const o = origin(v) || { lat: 0, lon: 0 };
      return toLocal(o, latlng.lat, latlng.lng);
    }
    const [dx, dy] = offset(v);
    return [latlng.lng - dx, latlng.lat - dy];
  }
  function metresToPixels(v, metres) {
    const a = map.latLngToContainerPoint(toMap(v, [0, 0]));
    const b = map.latLngToContainerPoint(toMap(v, [metres, 0]));
    return Math.max(1, a.distanceTo(b));
  }

  // --- vehicles -----------------------------------------------------------------------------------

  function vehicle(id) {
    let v = state.vehicles.get(id);
    if (v) return v;
    v = { id, colour: COLOURS[state.vehicles.size % COLOURS.length], status: null, plan: null, statusRx: null,
          track: [], layers: { plan: L.layerGroup(), track: null, marker: null, margins: [] }, card: null };
    v.layers.plan.addTo(map);
    state.vehicles.set(id, v);
    v.card = vehicleCard(v);
    $("#no-vehicles").hidden = true;
    const cards = [...state.vehicles.keys()].sort();
    $("#vehicles").insertBefore(v.card, $("#vehicles").children[cards.indexOf(id) + 1] || null);
    if (!state.selected) select(id);
    return v;
  }
  const online = (v) => v.status && v.status.state === "online";

  function vehicleCard(v) {
    const field = (name) => el("dd", { "data-field": name }, "–");
    const card = el("div", { class: "vehicle", "data-vehicle": v.id, style: `--colour:${v.colour}`,
                             onclick: () => select(v.id) },
      el("div", { class: "title" }, el("span", {}, v.id), el("span", { "data-field": "state" }, "–")),
      el("dl", {},
        el("dt", {}, "mode"), field("mode"),
        el("dt", {}, "control"), field("control"),
        el("dt", {}, "battery"), field("battery"),
        el("dt", {}, "position"), field("position"),
        el("dt", {}, "heading"), field("heading"),
        el("dt", {}, "mission"), field("mission"),
        el("dt", {}, "stops"), field("stops")));
    return card;
  }
  function setField(v, name, text, cls) {
    const node = v.card.querySelector(`[data-field="${name}"]`);
    node.textContent = text;
    node.className = cls || "";
  }

  function onStatus(v, message) {
    v.status = obj(message.data);
    v.statusRx = message.rx_t;
    v.seenAt = Date.now();
    const s = v.status;
    if (!online(v)) {
      setField(v, "state", "offline", "state-offline");
      v.card.classList.add("offline");
      drawMarker(v);
      renderHands();
      return;
    }
    v.card.classList.remove("offline");
    v.lastOnline = s;   // what an offline vehicle's map and tables keep showing
    setField(v, "state", "online", "state-online");
    setField(v, "mode", `${str(s.mode)}${s.armed === true ? " · armed" : s.armed === false ? " · disarmed" : ""}`);
    const control = obj(s.control);
    setField(v, "control", str(control.by, "") ? `${str(control.by)} (${str(control.mode, "?")})` : "–",
             control.by === "pilot" ? "control-pilot" : "");
    const battery = obj(s.battery);
    setField(v, "battery", num(battery.remaining) !== null
      ? `${(battery.remaining * 100).toFixed(0)} %` + (num(battery.drain_per_min) !== null
        ? ` (−${(battery.drain_per_min * 100).toFixed(1)} %/min${str(battery.drain_source, "") ? `, ${battery.drain_source}` : ""})` : "") : "–");
    const p = obj(s.position);
    setField(v, "position", num(p.x_m) !== null ? `x ${fmt(p.x_m)} m, y ${fmt(p.y_m)} m, alt ${fmt(p.rel_alt_m, 1)} m` : "–");
    setField(v, "heading", headingText(v));
    const progress = obj(s.progress);
    // progress.state (mission control's phase: "paused by the operator", ...) where the agent sends it.
    const phase = str(typeof progress.state === "string" ? progress.state : progress.phase, "none");
    setField(v, "mission", str(progress.mission, "") ? `${progress.mission}: ${phase} (${str(progress.supervision)})`
      : phase);
    const done = arr(progress.done).length, pending = arr(progress.pending_targets).length;
    const dropped = entries(progress.dropped).size;
    setField(v, "stops", progress.items !== undefined
      ? `${done} done, ${pending} targets pending${dropped ? `, ${dropped} dropped` : ""}; item ${str(progress.current_item)}/${str(progress.items)}`
      : "–");
    if (isPoint([p.x_m, p.y_m])) {
      const last = v.track[v.track.length - 1];
      if (!last || last[0] !== p.x_m || last[1] !== p.y_m) {
        v.track.push([p.x_m, p.y_m]);
        if (v.track.length > TRACK_POINTS) v.track.shift();
      }
    }
    drawTrack(v);
    drawMarker(v);
    const doneKey = JSON.stringify([progress.done, progress.dropped]);
    if (doneKey !== v.doneKey) {
      v.doneKey = doneKey;
      drawPlan(v);
      if (v.id === state.selected) renderHands();
    }
  }

  function course(v) {
    const p = obj(v.status && v.status.position);
    if (Number.isFinite(p.course_deg)) return p.course_deg;
    const n = v.track.length;            // an older agent: the last move of the track
    if (n < 2) return null;
    const [x0, y0] = v.track[n - 2], [x1, y1] = v.track[n - 1];
    return Math.hypot(x1 - x0, y1 - y0) < 0.5 ? null : (Math.atan2(x1 - x0, y1 - y0) * 180 / Math.PI + 360) % 360;
  }
  function headingText(v) {
    const c = course(v), p = obj(v.status.position);
    if (c === null) return "– (hovering)";
    return `${c.toFixed(0)}° (course over ground${num(p.ground_speed_m_s) !== null ? `, ${p.ground_speed_m_s.toFixed(1)} m/s` : ""})`;
  }

  function drawMarker(v) {
    const now = obj(v.status && v.status.position);
    if (isPoint([now.x_m, now.y_m])) v.lastPosition = now;
    const p = v.lastPosition;   // an offline vehicle stays where it was last seen, greyed
    if (!p) return;
    const c = course(v);
    const icon = L.divIcon({ className: "", iconSize: [24, 30], iconAnchor: [12, 15],
      html: el("div", { class: `vehicle-marker${online(v) ? "" : " offline"}`, "data-vehicle": v.id,
                        style: `--colour:${v.colour}` },
        c === null ? el("div", { class: "dot" }) : el("div", { class: "arrow", style: `transform: rotate(${c}deg)` }),
        el("span", { class: "name" }, v.id)) });
    const at = toMap(v, [p.x_m, p.y_m]);
    if (!v.layers.marker) {
      v.layers.marker = L.marker(at, { icon, zIndexOffset: 1000, keyboard: false }).addTo(map);
      v.layers.marker.on("click", () => select(v.id));
    } else {
      v.layers.marker.setLatLng(at).setIcon(icon);
    }
  }

  function drawTrack(v) {
    const latlngs = v.track.map((p) => toMap(v, p));
    if (!v.layers.track) {
      v.layers.track = L.polyline(latlngs, { color: v.colour, weight: 2, opacity: 0.6, dashArray: "2 4",
                                             className: `track track-${v.id}`, interactive: false }).addTo(map);
    } else {
      v.layers.track.setLatLngs(latlngs);
    }
  }

  // A retained message deleted on the broker: a plan gone is undrawn; a vehicle with neither a
  // status nor a plan left is removed from the page.
  function onCleared(message) {
    const v = state.vehicles.get(message.vehicle);
    if (!v) return;
    if (message.kind === "plan") { v.plan = null; drawPlan(v); renderHands(); }
    else v.status = null;
    if (v.status || v.plan) return;
    v.layers.plan.remove();
    for (const layer of [v.layers.track, v.layers.marker]) if (layer) layer.remove();
    v.card.remove();
    state.vehicles.delete(v.id);
    state.fitted.delete(v.id);
    if (state.selected === v.id) select([...state.vehicles.keys()][0] || null);
    $("#no-vehicles").hidden = state.vehicles.size > 0;
  }

  // --- the plan: route, stops in visiting order, zones and obstacles with their margins ----------

  function onPlan(v, message) {
    v.plan = obj(message.data).plan && typeof message.data.plan === "object" ? obj(message.data.plan) : null;
    drawPlan(v);
    if (v.plan && !state.fitted.has(v.id)) { state.fitted.add(v.id); fitAll(); }
    renderHands();
  }

  function polygonLatLngs(v, polygon) {
    return arr(polygon).filter(isPoint).map((p) => toMap(v, p));
  }

  function drawPlan(v) {
    const group = v.layers.plan;
    group.clearLayers();
    v.layers.margins = [];
    const plan = v.plan;
    if (!plan) return;
    const m = obj(plan.map);
    const margin = num(m.safety_margin_m);
    for (const o of arr(m.obstacles).map(obj)) {
      const ll = polygonLatLngs(v, o.polygon);
      if (ll.length < 3) continue;
      addMargin(v, ll, margin, "#5c6773");
      group.addLayer(L.polygon(ll, { color: "#5c6773", weight: 1, fillColor: "#8a96a3", fillOpacity: 0.45,
                                     className: `obstacle obstacle-${v.id}` })
        .bindTooltip(el("span", {}, `obstacle ${str(o.id)}${num(o.height) === null ? "" : `, ${o.height} m high`}`
          + (margin !== null ? `, margin ${margin} m` : ""))));
    }
    for (const z of arr(plan.zones).map(obj)) {
      const ll = polygonLatLngs(v, z.polygon);
      if (ll.length < 3) continue;
      addMargin(v, ll, margin, "#c92a2a");
      group.addLayer(L.polygon(ll, { color: "#c92a2a", weight: 2, fillColor: "#fa5252", fillOpacity: 0.25,
                                     className: `zone zone-${v.id}` })
        .bindTooltip(el("span", {}, `no-fly zone ${str(z.id)} (${v.id})` + (margin !== null ? `, margin ${margin} m` : ""))));
    }
    const route = obj(plan.route);
    const path = [];
    for (const leg of arr(route.legs)) {
      for (const p of arr(obj(leg).path).filter(isPoint)) {
        const ll = toMap(v, p);
        const last = path[path.length - 1];
        if (!last || !last.equals(ll)) path.push(ll);
      }
    }
    if (path.length) {
      group.addLayer(L.polyline(path, { color: v.colour, weight: 3, opacity: 0.85, className: `route route-${v.id}` }));
    }
    drawStops(v, group, route);
    if (isPoint(m.home)) {
      group.addLayer(L.marker(toMap(v, m.home), { keyboard: false, interactive: false,
        icon: L.divIcon({ className: "", iconSize: [16, 16], iconAnchor: [8, 8],
                          html: el("div", { class: "home-marker", style: `--colour:${v.colour}` }, "⌂") }) }));
    }
    refreshMargins();
    performance.mark(`umca-plan-${v.id}`);
  }

  function stopPositions(v, route) {
    const at = new Map();
    const m = obj(v.plan && v.plan.map);
    for (const w of arr(m.waypoints).map(obj)) if (str(w.id, "")) at.set(w.id, { at: w.at, kind: "waypoint" });
    for (const t of arr(m.targets).map(obj)) {
      if (str(t.id, "")) at.set(t.id, { at: t.at, kind: "target", task: str(t.task, ""), priority: num(t.priority) });
    }
    for (const leg of arr(route.legs).map(obj)) {   // an agent without plan.map: the legs' ends
      const path = arr(obj(leg).path);
      const end = path[path.length - 1];
      if (end && typeof leg.to === "string" && leg.to !== "home" && !at.has(leg.to)) at.set(leg.to, { at: end, kind: "stop" });
    }
    return at;
  }

  function drawStops(v, group, route) {
    const progress = obj(v.lastOnline && v.lastOnline.progress);
    const done = new Set(arr(progress.done));
    const dropped = new Map([...entries(v.plan && v.plan.dropped), ...entries(progress.dropped)]);
    const order = arr(route.order).filter((id) => typeof id === "string" && id !== "home");
    const positions = stopPositions(v, route);
    const number = new Map(order.map((id, i) => [id, i + 1]));
    for (const [id, info] of positions) {
      if (!isPoint(info.at)) continue;
      const stateName = done.has(id) ? "done" : dropped.has(id) ? "dropped" : number.has(id) ? "pending" : "unplanned";
      const label = stateName === "done" ? "✓" : stateName === "dropped" ? "✗" : number.has(id) ? String(number.get(id)) : "·";
      const tip = `${id}${info.task ? ` (${info.task}, priority ${info.priority ?? 0})` : ""}: ${stateName}`
        + (number.has(id) ? `, stop ${number.get(id)} of ${order.length}` : "") + (dropped.has(id) ? ` — ${str(dropped.get(id))}` : "");
      const icon = L.divIcon({ className: "", iconSize: [22, 22], iconAnchor: [11, 11],
        html: el("div", { class: `stop-label ${stateName}${info.kind === "waypoint" ? " waypoint" : ""}`,
                          style: `--colour:${v.colour}`, "data-vehicle": v.id, "data-stop": id,
                          "data-state": stateName, "data-order": number.get(id) ?? "" }, label) });
      group.addLayer(L.marker(toMap(v, info.at), { icon, keyboard: false }).bindTooltip(el("span", {}, tip)));
    }
  }

  // A keep-out margin drawn as a translucent outline 2 x margin wide: the outer half of the stroke is
  // exactly the polygon grown by the margin (round joins), at every zoom (re-sized on zoomend).
  function addMargin(v, latlngs, margin, colour) {
    if (!margin || latlngs.length < 3) return;
    const layer = L.polygon(latlngs, { color: colour, opacity: 0.18, fill: false, lineJoin: "round",
                                       weight: 1, interactive: false, className: `margin margin-${v.id}` });
    v.layers.plan.addLayer(layer);
    v.layers.margins.push({ layer, margin });
  }
  function refreshMargins() {
    for (const v of state.vehicles.values()) {
      for (const { layer, margin } of v.layers.margins) layer.setStyle({ weight: 2 * metresToPixels(v, margin) });
    }
  }

  function fitAll() {
    let bounds = null;
    for (const v of state.vehicles.values()) {
      v.layers.plan.eachLayer((layer) => {
        const b = layer.getBounds ? layer.getBounds() : layer.getLatLng ? L.latLngBounds([layer.getLatLng()]) : null;
        if (b && b.isValid()) bounds = bounds ? bounds.extend(b) : L.latLngBounds(b.getSouthWest(), b.getNorthEast());
      });
    }
    if (bounds) map.fitBounds(bounds.pad(0.08), { animate: false });
  }

  // --- the hands: select, draw a zone, place a target, pause / resume / return home --------------

  function select(id) {
    state.selected = id;
    for (const v of state.vehicles.values()) v.card.classList.toggle("selected", v.id === id);
    cancelMode();
    renderHands();
  }
  const selectedVehicle = () => state.vehicles.get(state.selected) || null;

  function renderHands() {
    const v = selectedVehicle();
    $("#hands").hidden = !v;
    if (!v) return;
    $("#hands-vehicle").textContent = v.id;
    $("#hands-vehicle").style.color = v.colour;
    const m = obj(v.plan && v.plan.map);
    const progress = obj(v.lastOnline && v.lastOnline.progress);
    const done = new Set(arr(progress.done));
    const dropped = entries(progress.dropped);
    const body = $("#targets tbody");
    const typed = new Map([...body.querySelectorAll("input")].filter((i) => i.dataset.dirty)
      .map((i) => [i.dataset.target, i.value]));   // keep what the operator is typing across updates
    const focused = document.activeElement && body.contains(document.activeElement) ? document.activeElement.dataset.target : null;
    $("#offline-note").hidden = online(v) || !v.status;
    body.replaceChildren(...arr(m.targets).map(obj).filter((t) => str(t.id, "")).map((t) => {
      const s = done.has(t.id) ? "done" : dropped.has(t.id) ? "dropped" : "pending";
      const input = el("input", { "data-target": t.id, value: typed.get(t.id) ?? str(t.priority, "0"),
                                  inputmode: "numeric", "aria-label": `priority of ${t.id}` });
      if (typed.has(t.id)) input.dataset.dirty = "1";
      input.addEventListener("input", () => { input.dataset.dirty = "1"; });
      return el("tr", { "data-target": t.id },
        el("td", {}, t.id), el("td", {}, str(t.task)), el("td", { class: s, title: str(dropped.get(t.id), "") }, s),
        el("td", {}, input),
        el("td", {}, el("button", { title: `remove_target ${t.id}`, "data-remove-target": t.id,
                                    onclick: () => send("remove_target", { target_id: t.id }, `remove_target ${t.id}`) }, "✕")));
    }));
    if (focused) {
      const input = body.querySelector(`input[data-target="${CSS.escape(focused)}"]`);
      if (input) input.focus();
    }
    $("#zones").replaceChildren(...arr(v.plan && v.plan.zones).map(obj).filter((z) => str(z.id, "")).map((z) => el("li", { "data-zone": z.id },
      el("span", {}, z.id),
      el("button", { title: `remove_no_fly_zone ${z.id}`, "data-remove-zone": z.id,
                     onclick: () => send("remove_no_fly_zone", { zone_id: z.id }, `remove_no_fly_zone ${z.id}`) }, "✕"))));
  }

  function setMode(mode) {
    cancelMode();
    if (!selectedVehicle()) return;
    state.mode = mode;
    $(`#${mode === "zone" ? "draw-zone" : "add-target"}`).classList.add("active");
    map.getContainer().classList.add("drawing");
    hint(mode === "zone" ? `Click the map for each vertex of the zone for ${state.selected}; Finish zone (or double-click) closes it, Esc cancels.`
                         : `Click the map where ${state.selected}'s new target is; Esc cancels.`);
    $("#draw-actions").hidden = mode !== "zone";
  }
  function cancelMode() {
    state.mode = null;
    state.draft = [];
    if (state.draftLayer) { state.draftLayer.remove(); state.draftLayer = null; }
    for (const id of ["draw-zone", "add-target"]) $(`#${id}`).classList.remove("active");
    if (map) map.getContainer().classList.remove("drawing");
    $("#draw-actions").hidden = true;
    $("#finish-zone").disabled = true;
    $("#zone-form").hidden = true;
    $("#target-form").hidden = true;
    hint(null);
  }
  function hint(text) {
    $("#hint").hidden = !text;
    $("#hint").textContent = text || "";
  }

  function onMapClick(e) {
    const v = selectedVehicle();
    if (!v || !state.mode) return;
    const [x, y] = fromMap(v, e.latlng);
    const point = [Math.round(x * 10) / 10, Math.round(y * 10) / 10];
    if (state.mode === "zone") {
      if (!$("#zone-form").hidden) return;
      state.draft.push(point);
      const latlngs = state.draft.map((p) => toMap(v, p));
      if (state.draftLayer) state.draftLayer.setLatLngs(latlngs);
      else state.draftLayer = L.polygon(latlngs, { color: "#c92a2a", dashArray: "4 4", weight: 2, fillOpacity: 0.1,
                                                   className: "draft", interactive: false }).addTo(map);
      $("#finish-zone").disabled = state.draft.length < 3;
      hint(`${state.draft.length} vertices; ${state.draft.length >= 3 ? "Finish zone closes it." : "at least 3."}`);
    } else if (state.mode === "target") {
      state.pendingTarget = point;
      if (state.draftLayer) state.draftLayer.remove();
      state.draftLayer = L.circleMarker(toMap(v, point), { radius: 7, color: v.colour, dashArray: "3 3",
                                                           className: "draft", interactive: false }).addTo(map);
      const form = $("#target-form");
      form.hidden = false;
      $("#target-at").textContent = `at x ${point[0]} m, y ${point[1]} m (${v.id}'s frame)`;
      form.elements.id.value = freshId(v, "T");
      form.elements.id.focus();
    }
  }

  function finishZone() {
    const v = selectedVehicle();
    if (!v || state.draft.length < 3) return;
    const form = $("#zone-form");
    form.hidden = false;
    form.elements.id.value = freshId(v, "Z");
    form.elements.id.focus();
  }

  function freshId(v, prefix) {
    const taken = new Set([...arr(v.plan && v.plan.map && v.plan.map.targets).map((t) => obj(t).id),
                           ...arr(v.plan && v.plan.zones).map((z) => obj(z).id)]);
    for (let n = 1; ; n++) { const id = `${prefix}-op${n}`; if (!taken.has(id)) return id; }
  }

  // A number where the operator typed one; otherwise the text as typed, for the agent to judge.
  function typedValue(text) {
    const trimmed = String(text).trim();
    return trimmed !== "" && isFinite(Number(trimmed)) ? Number(trimmed) : trimmed;
  }

  function sendZone(e) {
    e.preventDefault();
    const id = $("#zone-form").elements.id.value;
    send("add_no_fly_zone", { zone: { id, polygon: state.draft.slice() } }, `add_no_fly_zone ${id}`);
    cancelMode();
  }
  function sendTarget(e) {
    e.preventDefault();
    const f = $("#target-form").elements;
    const target = { id: f.id.value, at: state.pendingTarget, task: f.task.value, priority: typedValue(f.priority.value) };
    const duration = typedValue(f.duration.value);
    if (duration !== 0 && duration !== "") target.duration = duration;
    send("add_target", { target }, `add_target ${target.id}`);
    cancelMode();
  }
  function sendPriorities() {
    const priorities = {};
    for (const input of document.querySelectorAll("#targets tbody input")) {
      if (input.dataset.dirty) priorities[input.dataset.target] = typedValue(input.value);
    }
    if (!Object.keys(priorities).length) { hint("Change a priority in the table first."); return; }
    send("set_priority", { priorities }, `set_priority ${JSON.stringify(priorities)}`);
    for (const input of document.querySelectorAll("#targets tbody input")) delete input.dataset.dirty;
  }
  function confirmReturnHome() {
    const v = selectedVehicle();
    if (!v) return;
    $("#confirm-text").textContent = `Return ${v.id} home? The agent abandons the mission and flies back; resume continues it.`;
    $("#confirm").hidden = false;
    $("#confirm-yes").onclick = () => { $("#confirm").hidden = true; send("return_home", {}, "return_home", v.id); };
    $("#confirm-no").onclick = () => { $("#confirm").hidden = true; };
  }

  // Publish one event through the server; the answer carries the event id, the reply comes later.
  function send(type, fields, summary, vehicleId) {
    const target = vehicleId || state.selected;
    if (!target) return;
    const request = `r${++state.seq}`;
    state.requests.set(request, { vehicle: target, summary, sentAt: performance.now() });
    showAction(summary, "sending…", "waiting");
    if (!state.socket || state.socket.readyState !== WebSocket.OPEN) {
      showAction(summary, "not sent: no connection to the console server", "failed");
      return;
    }
    state.socket.send(JSON.stringify({ op: "send", request, vehicle: target, event: { type, ...fields } }));
  }
  function showAction(summary, text, result) {
    const box = $("#action");
    box.hidden = false;
    box.replaceChildren(el("div", {}, summary), el("div", { class: `result result-${result}`, id: "action-result",
                                                           "data-result": result }, text));
  }

  // --- the log ------------------------------------------------------------------------------------

  function logRow(message, kind, text, extraClass) {
    const row = el("div", { class: `log-row ${extraClass || ""}`, "data-kind": kind },
      el("span", { class: "muted" }, clock(message.rx_t)), el("span", {}, message.vehicle || ""),
      el("span", { class: "kind" }, kind), el("span", { class: "text" }, text));
    const log = $("#log");
    const atBottom = log.scrollTop + log.clientHeight >= log.scrollHeight - 4;
    log.append(row);
    while (log.children.length > LOG_ROWS) log.firstChild.remove();
    if (atBottom) log.scrollTop = log.scrollHeight;
    return row;
  }
  function eventSummary(data) {
    const t = data.type;
    const json = (x) => { try { return JSON.stringify(x) ?? "–"; } catch (err) { return "–"; } };
    if (t === "add_target" && data.target) return `add_target ${str(obj(data.target).id)} at ${json(obj(data.target).at)}`;
    if (t === "add_no_fly_zone" && data.zone) return `add_no_fly_zone ${str(obj(data.zone).id)} (${arr(obj(data.zone).polygon).length} vertices)`;
    if (t === "remove_target") return `remove_target ${str(data.target_id)}`;
    if (t === "remove_no_fly_zone") return `remove_no_fly_zone ${str(data.zone_id)}`;
    if (t === "set_priority") return `set_priority ${json(data.priorities)}`;
    return str(t);
  }
  function onEvent(message) {
    const data = obj(message.data);
    const row = logRow(message, message.ours ? "sent" : "event", `${eventSummary(data)}  [${str(data.id)}]`,
                       message.ours ? "ours" : "");
    row.dataset.eventId = str(data.id, "");
    row.querySelector(".text").append(" ", el("span", { class: "reply result result-waiting", "data-result": "waiting" },
                                              "→ waiting for the reply"));
    if (typeof data.id === "string") {
      state.eventRows.set(data.id, row);
      if (state.replies.has(data.id)) attachReply(row, state.replies.get(data.id));
    }
  }
  function replyText(message) {
    const r = obj(message.data);
    const parts = [`→ ${str(r.result)}`];
    const timing = [];
    if (num(r.handled_ms) !== null) timing.push(`agent ${r.handled_ms.toFixed(1)} ms`);
    if (num(message.rtt_ms) !== null) timing.push(`round trip ${message.rtt_ms.toFixed(0)} ms`);
    if (timing.length) parts.push(`(${timing.join(", ")})`);
    if (str(r.reason, "")) parts.push(`: ${r.reason}`);
    const dropped = [...entries(r.dropped).keys()];
    if (dropped.length) parts.push(` dropped ${dropped.join(", ")}`);
    return parts.join(" ");
  }
  // A result as a CSS class and data attribute: one of the contract's words, else "other".
  const RESULTS = new Set(["replanned", "replanned_with_drops", "accepted", "rejected", "failed", "waiting"]);
  const resultName = (x) => (RESULTS.has(x) ? x : "other");
  function attachReply(row, message) {
    const span = row.querySelector(".reply");
    span.textContent = replyText(message);
    span.className = `reply result result-${resultName(obj(message.data).result)}`;
    span.dataset.result = resultName(obj(message.data).result);
  }
  function onReply(message) {
    const r = obj(message.data);
    if (typeof r.id === "string") state.replies.set(r.id, message);
    const row = typeof r.id === "string" ? state.eventRows.get(r.id) : null;
    if (row) attachReply(row, message);
    else logRow(message, "reply", `[${str(r.id)}] ${replyText(message)}`);
    for (const [request, info] of state.requests) {
      if (info.eventId === r.id) {
        showAction(info.summary, replyText(message), resultName(r.result));
        state.requests.delete(request);
      }
    }
  }
  function onError(message) {
    const e = obj(message.data);
    logRow(message, e.source === "console" ? "unreadable" : "error",
           `${str(e.error)}${str(e.payload_excerpt, "") ? `  payload: ${e.payload_excerpt}` : ""}`, "error");
  }
  // A record the page could not draw (a bug of ours, or a shape nothing foresaw): said, not thrown.
  function unreadable(message, err) {
    const vehicleId = typeof message.vehicle === "string" ? message.vehicle : "";
    logRow({ rx_t: message.rx_t, vehicle: vehicleId }, "unreadable",
           `a ${str(message.kind, "message")} the page could not show (${str(err && err.message, "error")})`, "error");
    const v = state.vehicles.get(vehicleId);
    if (v) setField(v, "state", "unreadable", "state-offline");
  }
  function onAnswer(message) {
    const info = state.requests.get(message.request);
    if (!info) return;
    if (!message.ok) {
      showAction(info.summary, message.error, "failed");
      state.requests.delete(message.request);
      return;
    }
    info.eventId = message.event_id;
    if (state.replies.has(message.event_id)) onReply(state.replies.get(message.event_id));
    else {
      showAction(info.summary, `sent as ${message.event_id}; waiting for ${message.vehicle}'s reply`, "waiting");
      // The broker keeps no event for an agent that is not connected: say so rather than wait forever.
      setTimeout(() => {
        if (state.requests.get(message.request) === info) {
          showAction(info.summary, `no reply from ${message.vehicle} after ${REPLY_WAIT_S} s: is its agent online? `
                                   + "Send it again (a new id) if needed.", "failed");
          state.requests.delete(message.request);
        }
      }, REPLY_WAIT_S * 1000);
    }
  }

  // --- the socket ---------------------------------------------------------------------------------

  function setLink() {
    const link = $("#link");
    const ok = state.connected && state.brokerConnected;
    link.textContent = !state.connected ? "console server: disconnected" : ok ? "live" : "broker: disconnected";
    link.className = `badge${ok ? "" : " bad"}`;
  }

  function handle(message) {
    switch (message.kind) {
      case "snapshot": return onSnapshot(message);
      case "status":
      case "plan":
        if (typeof message.vehicle !== "string") return undefined;
        if (message.data === null) return onCleared(message);
        return message.kind === "status" ? onStatus(vehicle(message.vehicle), message) : onPlan(vehicle(message.vehicle), message);
      case "event": return onEvent(message);
      case "reply": return onReply(message);
      case "error": return onError(message);
      case "answer": return onAnswer(message);
      case "broker":
        state.brokerConnected = message.connected;
        setLink();
        return undefined;
      default: return undefined;
    }
  }

  function onSnapshot(message) {
    if (!map) {
      state.config = message.config || {};
      createMap(state.config);
    }
    $("#broker").textContent = `broker ${message.config.broker}, prefix ${message.config.prefix}`;
    state.brokerConnected = message.broker.connected;
    setLink();
    $("#log").replaceChildren();
    state.eventRows.clear();
    for (const [id, raw] of entries(message.vehicles)) {   // each on its own: one bad record draws nothing else wrong
      const entry = obj(raw);
      for (const part of [entry.status, entry.plan]) {
        if (!part) continue;
        try { handle(part); } catch (err) { console.warn("console: record not shown", err); unreadable({ ...obj(part), vehicle: id }, err); }
      }
    }
    for (const entry of arr(message.log)) {
      try { handle(obj(entry)); } catch (err) { console.warn("console: log entry not shown", err); unreadable(obj(entry), err); }
    }
  }

  function connect(delay = 500) {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const socket = new WebSocket(`${scheme}://${location.host}/ws`);
    state.socket = socket;
    socket.onopen = () => { state.connected = true; setLink(); delay = 500; };
    socket.onmessage = (e) => {
      let message;
      try { message = JSON.parse(e.data); } catch (err) { return; }
      try { handle(message); } catch (err) { console.warn("console: message not shown", err); unreadable(obj(message), err); }
    };
    socket.onclose = () => {
      state.connected = false;
      setLink();
      setTimeout(() => connect(Math.min(delay * 2, 8000)), delay);
    };
  }

  // An online vehicle whose status stopped coming (its agent or its link is stuck; the last will
  // comes only when the broker gives up on it) is shown as such, with the age of what is shown.
  const STALE_MS = 5000;
  setInterval(() => {
    for (const v of state.vehicles.values()) {
      if (!online(v) || !v.seenAt) continue;
      const age = Date.now() - v.seenAt;
      if (age > STALE_MS) setField(v, "state", `no status for ${Math.round(age / 1000)} s`, "state-offline");
      else if (v.card.querySelector('[data-field="state"]').textContent !== "online") setField(v, "state", "online", "state-online");
    }
  }, 1000);

  // --- wiring -------------------------------------------------------------------------------------

  $("#draw-zone").onclick = () => setMode("zone");
  $("#add-target").onclick = () => setMode("target");
  $("#finish-zone").onclick = finishZone;
  $("#cancel-draw").onclick = cancelMode;
  $("#zone-form").addEventListener("submit", sendZone);
  $("#target-form").addEventListener("submit", sendTarget);
  for (const button of document.querySelectorAll("form .cancel")) button.onclick = cancelMode;
  $("#pause").onclick = () => send("pause", {}, "pause");
  $("#resume").onclick = () => send("resume", {}, "resume");
  $("#return-home").onclick = confirmReturnHome;
  $("#set-priority").onclick = sendPriorities;
  document.addEventListener("keydown", (e) => {
    if (e.key === "Escape") { cancelMode(); $("#confirm").hidden = true; }
  });

  // For tests and benchmarks: where a local point of a vehicle is on the screen, and what is drawn.
  window.umcaConsole = {
    state,
    toScreen(vehicleId, point) {
      const v = state.vehicles.get(vehicleId);
      const p = map.latLngToContainerPoint(toMap(v, point));
      const box = map.getContainer().getBoundingClientRect();
      return { x: box.left + p.x, y: box.top + p.y };
    },
    route(vehicleId) {
      const v = state.vehicles.get(vehicleId);
      const out = [];
      v.layers.plan.eachLayer((layer) => {
        if (layer instanceof L.Polyline && !(layer instanceof L.Polygon)) {
          for (const ll of layer.getLatLngs()) out.push(fromMap(v, ll));
        }
      });
      return out;
    },
    fit: fitAll,
    get map() { return map; },
  };

  connect();
})();
