// The crosswalk controller's operator console. Plain script, no build step and no
// library: it only reads and writes the API it is served by, through relative URLs, so
// it works behind a proxy that adds a path prefix and on a network without internet.
"use strict";

const TOKEN_KEY = "crosswalk.console.token";
const AUDIT_PAGE = 20;

const OBLIGATIONS = {
  stop: "Stop while a pedestrian is in the zone",
  yield: "Yield: may pass a pedestrian far enough away",
};
const ZONES = {
  full_roadway: "Whole crosswalk",
  half_roadway: "Ego's half of the road",
  lanes: "Ego's lane and adjacent lanes",
};
const CAUSES = {
  no_relevant_pedestrian: "No relevant pedestrian",
  time_advantage: "Passing on time advantage",
  past_stopping_point: "Already past the stopping point",
  comfortable_stop_possible: "Comfortable stop possible",
  hard_stop_needed: "Hard stop needed",
  cannot_stop: "Cannot stop in time",
  speed_up_clears: "Speeding up clears the pedestrian",
  brake_into_buffer: "Braking into the buffer",
  least_bad_escape: "No escape keeps the clearance: least bad one",
  path_cleared: "Path cleared",
  passed_stopping_point: "Passed the stopping point",
  cleared_crosswalk: "Cleared the crosswalk",
  stale_input: "Perception stale",
  invalid_input: "Perception invalid",
  clock_went_backwards: "Perception clock went backwards",
  qmdp_action: "POMDP action",
};

const $ = (selector, root = document) => root.querySelector(selector);

function el(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attributes)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === undefined || child === null) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

// ---------------------------------------------------------------------------------
// The token: asked for when a change needs it, kept in this tab's session storage
// (gone when the tab closes), sent only to this server.

const token = {
  get() {
    try { return sessionStorage.getItem(TOKEN_KEY) || ""; } catch { return ""; }
  },
  set(value) {
    try {
      if (value) sessionStorage.setItem(TOKEN_KEY, value);
      else sessionStorage.removeItem(TOKEN_KEY);
    } catch { /* storage refused: the token lasts as long as the page */ }
    memoryToken = value;
    showToken();
  },
};
let memoryToken = "";
const currentToken = () => token.get() || memoryToken;

function showToken() {
  const state = $("#token-state");
  const set = Boolean(currentToken());
  state.textContent = set ? "Token set for this tab" : "No token";
  state.classList.toggle("set", set);
}

function askForToken(why) {
  banner(why + " Enter a token above and try again.", true);
  $("#token-input").focus();
}

// ---------------------------------------------------------------------------------
// The API.

class ApiFailure extends Error {
  constructor(status, body) {
    super((body && body.detail) || `HTTP ${status}`);
    this.status = status;
    this.body = body || {};
  }
}

async function api(method, path, { body, etag, auth = false } = {}) {
  const headers = { Accept: "application/json" };
  const secret = currentToken();
  if (secret && (auth || method !== "GET" || readsNeedToken)) headers.Authorization = `Bearer ${secret}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (etag) headers["If-Match"] = etag;
  let response;
  try {
    response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body), cache: "no-store" });
  } catch (err) {
    throw new ApiFailure(0, { error: "network", detail: `The controller did not answer (${err.message}).` });
  }
  const text = await response.text();
  let json = null;
  try { json = text ? JSON.parse(text) : null; } catch { json = null; }
  if (!response.ok) {
    if (response.status === 401 && method === "GET" && !auth) readsNeedToken = true;
    throw new ApiFailure(response.status, json);
  }
  return { body: json, etag: response.headers.get("ETag") };
}
let readsNeedToken = false;

// What an operator should read for a refused request: the API's own sentence, with
// what to do about the usual ones.
function explain(failure, what) {
  const body = failure.body || {};
  switch (failure.status) {
    case 0:
      return body.detail;
    case 401:
      return `No token was sent, and ${what} needs one. ${body.detail || ""}`.trim();
    case 403:
      if (body.error === "insufficient_scope") {
        return `This token may not do that: ${what} needs the ${body.scope} scope.`;
      }
      return `The token was refused (${body.error}): ${body.detail}`;
    case 412:
      return `Someone else changed this since you loaded it: the controller is at revision ${String(body.current_etag ?? "?").replaceAll("\"", "")}. ` +
        `The form now shows the current value; make your change again on it and save.`;
    case 422:
      return `Not saved: ${body.detail}`;
    default:
      return `${what} failed (HTTP ${failure.status}, ${body.error || "no error code"}): ${body.detail || ""}`;
  }
}

function banner(text, isError = false) {
  const node = $("#banner");
  node.textContent = text;
  node.hidden = !text;
  node.classList.toggle("error", isError);
}

function setStatus(node, text, kind = "") {
  node.textContent = text;
  node.className = `status ${kind}`;
}

// ---------------------------------------------------------------------------------
// Rules: the map, the table and one state's panel.

const rules = { list: [], byCode: new Map(), selected: null, mapReady: null };

function zoneKind(rule) { return rule.zone.kind; }
function ruleClass(rule) { return `c-${rule.obligation}-${zoneKind(rule)}`; }

function describeZone(zone) {
  switch (zone.kind) {
    case "full_roadway": return ZONES.full_roadway;
    case "half_roadway": {
      const parts = [ZONES.half_roadway];
      if (zone.extra_lane) parts.push("plus one lane");
      if (zone.extra_margin_m) parts.push(`plus ${zone.extra_margin_m} m`);
      return parts.join(", ");
    }
    case "lanes": return `Ego's lane and ${zone.adjacent} adjacent lane${zone.adjacent === 1 ? "" : "s"} each side`;
    default: return zone.kind;
  }
}

function describeRule(rule) {
  return `${rule.obligation === "stop" ? "Stop" : "Yield"}, ${describeZone(rule.zone).toLowerCase()}`;
}

async function loadMap() {
  const response = await fetch("console/us-states.svg");
  if (!response.ok) throw new Error(`the map did not load (HTTP ${response.status})`);
  const text = await response.text();
  const svg = new DOMParser().parseFromString(text, "image/svg+xml").documentElement;
  const map = $("#map");
  map.replaceChildren(document.importNode(svg, true));
  map.addEventListener("click", (event) => {
    const target = event.target.closest("[data-state]");
    if (target) selectState(target.getAttribute("data-state"));
  });
}

function buildLegend() {
  const items = [];
  for (const obligation of ["stop", "yield"]) {
    for (const zone of ["full_roadway", "half_roadway", "lanes"]) {
      const count = rules.list.filter((r) => r.rule.obligation === obligation && zoneKind(r.rule) === zone).length;
      const swatch = el("span", { class: "swatch" });
      swatch.style.background = `var(--${obligation}-${zone === "full_roadway" ? "full" : zone === "half_roadway" ? "half" : "lanes"})`;
      items.push(el("li", { "data-legend": `${obligation}-${zone}` }, swatch, `${obligation === "stop" ? "Stop" : "Yield"} · ${ZONES[zone].toLowerCase()} (${count})`));
    }
  }
  items.push(el("li", {}, el("span", { class: "swatch outline" }), `Operator override (${rules.list.filter((r) => r.overridden).length})`));
  items.push(el("li", {}, el("span", { class: "swatch dashed" }), `Unverified shipped row (${rules.list.filter((r) => !r.verified).length})`));
  $("#legend").replaceChildren(...items);
}

function paintMap() {
  for (const node of document.querySelectorAll("#map .state[data-state]")) {
    const code = node.getAttribute("data-state");
    const rule = rules.byCode.get(code);
    node.setAttribute("class", "state");
    if (!rule) continue;
    node.classList.add(ruleClass(rule.rule));
    if (rule.overridden) node.classList.add("overridden");
    else if (!rule.verified) node.classList.add("unverified");
    if (code === rules.selected) node.classList.add("selected");
    const title = node.querySelector("title") || node.appendChild(document.createElementNS("http://www.w3.org/2000/svg", "title"));
    title.textContent = `${rule.state_name}: ${describeRule(rule.rule)}${rule.overridden ? " (override)" : ""}`;
  }
  for (const label of document.querySelectorAll("#map .box text")) {
    const rule = rules.byCode.get(label.textContent);
    label.classList.toggle("light", Boolean(rule && zoneKind(rule.rule) === "lanes"));
  }
}

function fillRulesTable() {
  const rows = rules.list.map((r) => el("tr", { class: "clickable", "data-state": r.state_code, onclick: () => selectState(r.state_code) },
    el("td", {}, el("strong", { text: r.state_code }), " ", r.state_name),
    el("td", { text: r.rule.obligation }),
    el("td", { text: describeZone(r.rule.zone) }),
    el("td", {}, r.overridden ? el("span", { class: "badge override", text: "override" }) : r.verified ? r.shipped.statute : el("span", { class: "badge unverified", text: "unverified" })),
    el("td", { class: "num", text: r.revision })));
  $("#rules-table tbody").replaceChildren(...rows);
  const overridden = rules.list.filter((r) => r.overridden).length;
  $("#rules-summary").textContent = `${rules.list.length} jurisdictions, ${overridden} overridden`;
}

async function loadRules() {
  const { body } = await api("GET", "v1/rules");
  rules.list = body.rules;
  rules.byCode = new Map(body.rules.map((r) => [r.state_code, r]));
  await rules.mapReady;
  paintMap();
  buildLegend();
  fillRulesTable();
  if (rules.selected) showState(rules.selected);
}

function selectState(code) {
  rules.selected = code;
  paintMap();
  showState(code);
}

// The editor keeps what the operator typed while the state's data refreshes.
function ruleForm(rule) {
  const zone = rule.zone;
  const obligation = el("select", { name: "obligation", id: "rule-obligation" },
    ...Object.entries(OBLIGATIONS).map(([value, text]) => el("option", { value, selected: rule.obligation === value }, text)));
  const kind = el("select", { name: "kind", id: "rule-zone-kind" },
    ...Object.entries(ZONES).map(([value, text]) => el("option", { value, selected: zone.kind === value }, text)));
  const extraLane = el("input", { type: "checkbox", name: "extra_lane", id: "rule-extra-lane", checked: Boolean(zone.extra_lane) });
  const extraMargin = el("input", { type: "number", name: "extra_margin_m", id: "rule-extra-margin", step: "any", value: zone.extra_margin_m ?? 0 });
  const adjacent = el("input", { type: "number", name: "adjacent", id: "rule-adjacent", step: "1", value: zone.adjacent ?? 0 });
  const field = (name, label, input, hint) => el("label", { "data-field": name }, label, input, hint ? el("span", { class: "muted", text: hint }) : null, el("span", { class: "field-error", "data-error-for": name }));
  const halfOnly = el("div", { class: "zone-half" },
    el("label", { class: "check", "data-field": "zone.extra_lane" }, extraLane, "One lane more", el("span", { class: "field-error", "data-error-for": "zone.extra_lane" })),
    field("zone.extra_margin_m", "Extra margin on the far side, m", extraMargin, "in [0, 50]"));
  const lanesOnly = el("div", { class: "zone-lanes" }, field("zone.adjacent", "Adjacent lanes each side", adjacent, "0 to 16"));
  const showZoneFields = () => {
    halfOnly.hidden = kind.value !== "half_roadway";
    lanesOnly.hidden = kind.value !== "lanes";
  };
  kind.addEventListener("change", showZoneFields);
  showZoneFields();
  const form = el("form", { id: "rule-form", novalidate: true },
    field("obligation", "Obligation", obligation),
    field("zone.kind", "Zone", kind),
    halfOnly, lanesOnly);
  form.read = () => {
    const value = { obligation: obligation.value, zone: { kind: kind.value } };
    if (kind.value === "half_roadway") {
      value.zone.extra_lane = extraLane.checked;
      value.zone.extra_margin_m = Number(extraMargin.value);
    } else if (kind.value === "lanes") {
      value.zone.adjacent = Number(adjacent.value);
    }
    return value;
  };
  return form;
}

function showFieldError(form, failure) {
  for (const node of form.querySelectorAll(".field-error")) node.textContent = "";
  for (const node of form.querySelectorAll(".invalid")) node.classList.remove("invalid");
  const field = failure && failure.body && failure.body.field;
  if (!field) return false;
  const slot = form.querySelector(`[data-error-for="${CSS.escape(field)}"]`);
  if (!slot) return false;
  slot.textContent = failure.body.detail;
  const input = slot.parentElement.querySelector("input, select");
  if (input) input.classList.add("invalid");
  return true;
}

function showState(code) {
  const rule = rules.byCode.get(code);
  const panel = $("#state-panel");
  if (!rule) return;
  const shipped = rule.shipped;
  const sources = shipped.sources.map((url) => el("li", {}, el("a", { href: url, rel: "noreferrer noopener", target: "_blank", text: url })));
  const status = el("p", { class: "status", id: "rule-status", role: "status" });
  const form = ruleForm(rule.rule);
  const save = el("button", { type: "button", id: "rule-save", text: rule.overridden ? "Save override" : "Override the shipped row" });
  const restore = el("button", { type: "button", class: "secondary", id: "rule-restore", text: "Restore the shipped row", disabled: !rule.overridden });
  const etag = `"${rule.revision}"`;
  save.addEventListener("click", async () => {
    if (!currentToken()) return askForToken("Overriding a rule needs a token with the rules.write scope.");
    setStatus(status, "Saving…");
    try {
      await api("PUT", `v1/rules/${code}`, { body: form.read(), etag });
      showFieldError(form, null);
      await loadRules();
      setStatus($("#rule-status"), `Saved: ${code}'s override is in force.`, "ok");
    } catch (failure) {
      await refuse(failure, form, status, "Overriding a rule");
    }
  });
  restore.addEventListener("click", async () => {
    if (!currentToken()) return askForToken("Restoring a rule needs a token with the rules.write scope.");
    setStatus(status, "Restoring…");
    try {
      await api("DELETE", `v1/rules/${code}/override`, { etag });
      await loadRules();
      setStatus($("#rule-status"), `Restored: ${code}'s shipped row is in force again.`, "ok");
    } catch (failure) {
      await refuse(failure, form, status, "Restoring a rule");
    }
  });
  panel.replaceChildren(
    el("h2", {}, `${rule.state_name} `, el("small", { text: code })),
    el("dl", {},
      el("dt", { text: "In force" }), el("dd", { id: "rule-in-force" }, describeRule(rule.rule), " ", rule.overridden ? el("span", { class: "badge override", text: "override" }) : null),
      el("dt", { text: "Revision" }), el("dd", { id: "rule-revision", text: `${rule.revision}${rule.revision === 0 ? " (shipped row)" : ""}` })),
    el("h3", { text: "Shipped row" }),
    el("dl", {},
      el("dt", { text: "Rule" }), el("dd", { text: describeRule(shipped.rule) }),
      el("dt", { text: "Statute" }), el("dd", { text: shipped.statute || "—" }),
      el("dt", { text: "Research" }), el("dd", {}, shipped.verified ? "verified" : el("span", { class: "badge unverified", text: "unverified: the conservative default" }))),
    sources.length ? el("ul", { class: "sources" }, sources) : null,
    el("h3", { text: rule.overridden ? "Edit the override" : "Override" }),
    form,
    el("div", { class: "actions" }, save, restore),
    status);

  async function refuse(failure, formNode, statusNode, what) {
    if (failure.status === 412) {
      await loadRules();
      setStatus($("#rule-status"), explain(failure, what), "error");
      return;
    }
    const placed = failure.status === 422 && showFieldError(formNode, failure);
    setStatus(statusNode, placed ? "Not saved: see the field marked above." : explain(failure, what), "error");
    if (failure.status === 401) askForToken(`${what} needs a token.`);
  }
}

// ---------------------------------------------------------------------------------
// Parameters: one field per property of the document's ControllerParams schema.

const params = { schema: null, etag: null, value: null };

function unitOf(name) {
  const units = [["_mps2", "m/s²"], ["_mps", "m/s"], ["_per_s", "1/s"], ["_s", "s"], ["_m", "m"]];
  for (const [suffix, unit] of units) if (name.endsWith(suffix)) return unit;
  return "";
}

function rangeOf(property) {
  const lo = property.exclusiveMinimum ?? property.minimum;
  const hi = property.exclusiveMaximum ?? property.maximum;
  if (lo === undefined && hi === undefined) return "";
  const open = property.exclusiveMinimum !== undefined ? "(" : "[";
  const close = property.exclusiveMaximum !== undefined ? ")" : "]";
  return `${open}${lo ?? "−∞"}, ${hi ?? "∞"}${close}`;
}

function resolve(doc, schema) {
  let node = schema;
  while (node && node.$ref) node = doc.components.schemas[node.$ref.split("/").pop()];
  if (node && node.oneOf && !node.type) return node;
  return node;
}

function enumOf(doc, property) {
  const node = resolve(doc, property);
  if (node.enum) return node.enum;
  if (node.oneOf) return node.oneOf.flatMap((option) => resolve(doc, option).enum || []);
  return null;
}

async function loadParams() {
  const [docReply, reply] = await Promise.all([
    params.schema ? Promise.resolve(null) : api("GET", "openapi.json"),
    api("GET", "v1/params"),
  ]);
  if (docReply) params.schema = docReply.body;
  params.value = reply.body;
  params.etag = reply.etag;
  $("#params-revision").textContent = `revision ${reply.etag ? reply.etag.replaceAll('"', "") : "?"}`;
  renderParams();
}

function renderParams() {
  const doc = params.schema;
  const schema = doc.components.schemas.ControllerParams;
  const required = new Set(schema.required || []);
  const fields = Object.entries(schema.properties).map(([name, property]) => {
    const choices = enumOf(doc, property);
    const value = params.value[name];
    let input;
    if (choices) {
      input = el("select", { name, id: `param-${name}` }, ...choices.map((choice) => el("option", { value: choice, selected: value === choice }, choice)));
    } else {
      input = el("input", { type: "number", step: "any", name, id: `param-${name}`, value: value ?? "" });
      const lo = property.exclusiveMinimum ?? property.minimum;
      const hi = property.exclusiveMaximum ?? property.maximum;
      if (lo !== undefined) input.min = lo;
      if (hi !== undefined) input.max = hi;
    }
    const unit = unitOf(name);
    const range = rangeOf(property);
    const description = (resolve(doc, property).description || property.description || "").split("\n")[0];
    return el("label", { "data-field": name },
      el("span", { class: "name", text: name }),
      input,
      el("span", { class: "range", text: [range && `in ${range}`, unit, required.has(name) ? "" : "optional"].filter(Boolean).join(" · ") }),
      description ? el("span", { class: "help", text: description }) : null,
      el("span", { class: "field-error", "data-error-for": name }));
  });
  $("#params-form").replaceChildren(...fields);
}

function readParams() {
  const doc = params.schema;
  const schema = doc.components.schemas.ControllerParams;
  const value = {};
  for (const name of Object.keys(schema.properties)) {
    const input = $(`#param-${CSS.escape(name)}`);
    if (!input) continue;
    if (input.tagName === "SELECT") value[name] = input.value;
    else if (input.value !== "") value[name] = Number(input.value);
  }
  return value;
}

async function saveParams() {
  const status = $("#params-status");
  if (!currentToken()) return askForToken("Changing the parameters needs a token with the params.write scope.");
  setStatus(status, "Saving…");
  const form = $("#params-form");
  try {
    await api("PUT", "v1/params", { body: readParams(), etag: params.etag });
    showFieldError(form, null);
    await loadParams();
    setStatus(status, "Saved: the controller uses these parameters from its next tick.", "ok");
  } catch (failure) {
    if (failure.status === 412) {
      await loadParams();
      setStatus(status, explain(failure, "Changing the parameters"), "error");
      return;
    }
    const placed = failure.status === 422 && showFieldError(form, failure);
    setStatus(status, placed ? `Not saved: ${failure.body.field} is out of range (marked above).` : explain(failure, "Changing the parameters"), "error");
  }
}

// ---------------------------------------------------------------------------------
// The fleet, live: GET v1/fleet/events read as a stream (fetch, so the token can go in
// a header when reads need one; EventSource cannot send headers).

const fleet = { vehicles: new Map(), received: new Map(), modeSince: new Map(), controller: null, events: 0, lastEvent: null };

function fmt(x, digits = 2) {
  return x === null || x === undefined || !Number.isFinite(x) ? "—" : x.toFixed(digits);
}

function reasonNumbers(reason) {
  const parts = [];
  if (Number.isFinite(reason.speed_mps)) parts.push(`v ${fmt(reason.speed_mps, 1)} m/s`);
  if (Number.isFinite(reason.distance_to_stop_m)) parts.push(`d ${fmt(reason.distance_to_stop_m, 1)} m`);
  if (Number.isFinite(reason.comfort_stop_distance_m)) parts.push(`d_cmf ${fmt(reason.comfort_stop_distance_m, 1)} m`);
  if (Number.isFinite(reason.time_advantage_s)) parts.push(`τ ${fmt(reason.time_advantage_s, 2)} s`);
  if (reason.pedestrian_id !== null && reason.pedestrian_id !== undefined) parts.push(`pedestrian ${reason.pedestrian_id}`);
  return parts.join(", ");
}

// The stream does not send a vehicle again while its perception stays younger than this
// (the server's LIVE_PERCEPTION_S); it sends it when the perception stops being live.
const LIVE_S = 0.2;

// A live vehicle stays live until an event says otherwise; an older perception ages
// from the age it was sent with.
function ageOf(vehicle, now) {
  if (vehicle.perception_age_s === null || vehicle.perception_age_s === undefined) return null;
  if (vehicle.perception_age_s < LIVE_S) return vehicle.perception_age_s;
  const received = fleet.received.get(vehicle.vehicle_id) ?? now;
  return vehicle.perception_age_s + (now - received) / 1000;
}

function ageText(age) {
  if (age === null) return "never";
  return age < LIVE_S ? `live (< ${LIVE_S} s)` : `${fmt(age, age < 10 ? 2 : 0)} s`;
}

function fleetRow(vehicle, changed) {
  const cause = vehicle.reason && vehicle.reason.cause ? vehicle.reason.cause.kind : "";
  const age = ageOf(vehicle, performance.now());
  return el("tr", { "data-vehicle": vehicle.vehicle_id, "data-mode": vehicle.mode, "data-mode-since": fleet.modeSince.get(vehicle.vehicle_id), class: changed ? "changed" : null },
    el("td", {}, el("strong", { text: vehicle.vehicle_id })),
    el("td", {}, el("span", { class: `mode mode-${vehicle.mode}`, text: vehicle.mode.replaceAll("_", " ") })),
    el("td", { text: CAUSES[cause] || cause }),
    el("td", { class: "num", text: vehicle.reason ? reasonNumbers(vehicle.reason) : "" }),
    el("td", { text: vehicle.state_code || "—" }),
    el("td", { class: `num age${age !== null && age >= LIVE_S ? " stale" : ""}`, text: ageText(age) }),
    el("td", { class: "num", text: vehicle.last_accel_mps2 === null || vehicle.last_accel_mps2 === undefined ? "—" : `${fmt(vehicle.last_accel_mps2)} m/s²` }));
}

function renderFleet(changedIds = new Set()) {
  const ids = [...fleet.vehicles.keys()].sort();
  $("#fleet-table tbody").replaceChildren(...ids.map((id) => fleetRow(fleet.vehicles.get(id), changedIds.has(id))));
  const modes = {};
  for (const v of fleet.vehicles.values()) modes[v.mode] = (modes[v.mode] || 0) + 1;
  $("#fleet-summary").textContent = `${ids.length} vehicle${ids.length === 1 ? "" : "s"}` +
    (ids.length ? ": " + Object.entries(modes).map(([mode, n]) => `${n} ${mode.replaceAll("_", " ")}`).join(", ") : "");
}

function applyFleetEvent(kind, data) {
  const now = performance.now();
  if (kind === "snapshot") {
    fleet.vehicles.clear();
    fleet.received.clear();
    fleet.modeSince.clear();
  }
  const changed = new Set();
  for (const vehicle of data.vehicles || []) {
    const before = fleet.vehicles.get(vehicle.vehicle_id);
    if (before && before.mode !== vehicle.mode) {
      changed.add(vehicle.vehicle_id);
      // When this page learned of the change (ms since the epoch), for whoever watches it.
      fleet.modeSince.set(vehicle.vehicle_id, Date.now());
    }
    fleet.vehicles.set(vehicle.vehicle_id, vehicle);
    fleet.received.set(vehicle.vehicle_id, now);
  }
  for (const id of data.removed || []) {
    fleet.vehicles.delete(id);
    fleet.received.delete(id);
    fleet.modeSince.delete(id);
  }
  fleet.events += 1;
  fleet.lastEvent = new Date();
  renderFleet(changed);
  setStatus($("#fleet-status"), `Live: updated ${fleet.lastEvent.toLocaleTimeString()}.`, "ok");
}

async function streamFleet() {
  const headers = { Accept: "text/event-stream" };
  if (readsNeedToken && currentToken()) headers.Authorization = `Bearer ${currentToken()}`;
  fleet.controller = new AbortController();
  const response = await fetch("v1/fleet/events", { headers, signal: fleet.controller.signal, cache: "no-store" });
  if (!response.ok) {
    let body = null;
    try { body = await response.json(); } catch { body = null; }
    if (response.status === 401) readsNeedToken = true;
    throw new ApiFailure(response.status, body);
  }
  const reader = response.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) throw new ApiFailure(0, { detail: "The controller ended the fleet stream." });
    buffer += decoder.decode(value, { stream: true });
    let end;
    while ((end = buffer.search(/\r?\n\r?\n/)) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end).replace(/^\r?\n\r?\n/, "");
      let kind = "message";
      const data = [];
      for (const line of block.split(/\r?\n/)) {
        if (line.startsWith("event:")) kind = line.slice(6).trim();
        else if (line.startsWith("data:")) data.push(line.slice(5).replace(/^ /, ""));
      }
      if (data.length) applyFleetEvent(kind, JSON.parse(data.join("\n")));
    }
  }
}

async function runFleet() {
  let wait = 500;
  while (currentView === "fleet") {
    try {
      await streamFleet();
    } catch (failure) {
      if (failure.name === "AbortError" || currentView !== "fleet") return;
      const why = failure instanceof ApiFailure ? explain(failure, "Reading the fleet") : failure.message;
      setStatus($("#fleet-status"), `Disconnected: ${why} Retrying in ${(wait / 1000).toFixed(1)} s.`, "error");
      await new Promise((resolve) => setTimeout(resolve, wait));
      wait = Math.min(wait * 2, 10000);
    }
  }
}

// Ages of vehicles that are not live grow between events: the client adds the time.
setInterval(() => {
  if (currentView !== "fleet") return;
  const now = performance.now();
  for (const row of document.querySelectorAll("#fleet-table tbody tr")) {
    const vehicle = fleet.vehicles.get(row.getAttribute("data-vehicle"));
    const age = vehicle && ageOf(vehicle, now);
    if (age === null || age === undefined || age < LIVE_S) continue;
    const cell = row.querySelector("td.age");
    cell.textContent = ageText(age);
    cell.classList.add("stale");
  }
}, 250);

// ---------------------------------------------------------------------------------
// The audit log: newest first, a page at a time.

const audit = { pages: [null], index: 0, next: null };

function brief(value, other, target) {
  if (value === null || value === undefined) return target === "params" ? "the defaults" : "—";
  if (value.obligation && value.zone) return describeRule(value);
  // Parameters: only the fields that differ from the other side of the change.
  if (other && typeof other === "object") {
    const changed = Object.keys(value).filter((key) => JSON.stringify(value[key]) !== JSON.stringify(other[key]));
    if (changed.length) return changed.map((key) => `${key}: ${JSON.stringify(value[key])}`).join("\n");
  }
  return JSON.stringify(value);
}

async function loadAudit() {
  const status = $("#audit-status");
  if (!currentToken()) {
    $("#audit-table tbody").replaceChildren();
    setStatus(status, "Reading the audit log needs a token with the audit.read scope: it names who changed what. Enter one above.", "error");
    return;
  }
  const before = audit.pages[audit.index];
  const query = `v1/audit?limit=${AUDIT_PAGE}${before === null ? "" : `&before=${before}`}`;
  try {
    const { body } = await api("GET", query, { auth: true });
    audit.next = body.next_before ?? null;
    const rows = body.entries.map((entry) => el("tr", { "data-audit": entry.id },
      el("td", { class: "num", text: entry.id }),
      el("td", { class: "num", text: new Date(entry.at_ns / 1e6).toISOString().replace("T", " ").replace(/\.\d+Z$/, "") }),
      el("td", { text: entry.actor }),
      el("td", {}, el("code", { text: entry.action }), " ", entry.target),
      el("td", { class: "num", text: entry.revision }),
      el("td", { class: "json", text: brief(entry.before, entry.after, entry.target) }),
      el("td", { class: "json", text: brief(entry.after, entry.before, entry.target) })));
    $("#audit-table tbody").replaceChildren(...rows);
    setStatus(status, body.entries.length ? `Page ${audit.index + 1}, newest first.` : "No changes recorded.");
    $("#audit-newer").disabled = audit.index === 0;
    $("#audit-older").disabled = audit.next === null;
  } catch (failure) {
    setStatus(status, explain(failure, "Reading the audit log"), "error");
  }
}

// ---------------------------------------------------------------------------------
// Views.

let currentView = null;

async function show(view) {
  if (!["rules", "params", "fleet", "audit"].includes(view)) view = "rules";
  const entering = currentView !== view;
  if (fleet.controller && entering) fleet.controller.abort();
  currentView = view;
  for (const section of document.querySelectorAll(".view")) section.hidden = section.id !== `view-${view}`;
  for (const link of document.querySelectorAll("nav a[data-view]")) link.classList.toggle("active", link.dataset.view === view);
  banner("");
  try {
    if (view === "rules") await loadRules();
    else if (view === "params") await loadParams();
    else if (view === "audit") await loadAudit();
    else if (view === "fleet" && entering) runFleet();
  } catch (failure) {
    if (failure instanceof ApiFailure) {
      banner(explain(failure, "Reading the controller"), true);
      if (failure.status === 401) askForToken("This controller needs a token even to read.");
    } else {
      banner(`The console failed: ${failure.message}`, true);
    }
  }
}

function start() {
  memoryToken = token.get();
  showToken();
  $("#token-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const value = $("#token-input").value.trim();
    $("#token-input").value = "";
    token.set(value);
    banner("");
    currentView = null;
    show(location.hash.slice(1));
  });
  $("#token-forget").addEventListener("click", () => {
    token.set("");
    if (currentView === "audit") loadAudit();
  });
  $("#params-save").addEventListener("click", saveParams);
  $("#params-reload").addEventListener("click", () => loadParams().then(() => setStatus($("#params-status"), "")));
  $("#audit-older").addEventListener("click", () => {
    if (audit.next === null) return;
    audit.pages[audit.index + 1] = audit.next;
    audit.index += 1;
    loadAudit();
  });
  $("#audit-newer").addEventListener("click", () => {
    if (audit.index === 0) return;
    audit.index -= 1;
    loadAudit();
  });
  rules.mapReady = loadMap().catch((err) => banner(`The map failed to load: ${err.message}`, true));
  window.addEventListener("hashchange", () => show(location.hash.slice(1)));
  show(location.hash.slice(1));
}

document.addEventListener("DOMContentLoaded", start);
