// hibridge live page: no build step, no external resources.
"use strict";
const $ = (id) => document.getElementById(id);
let sid = null, ws = null;

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

function showError(msg) { $("err").textContent = msg || ""; }

async function api(method, path, body) {
  const r = await fetch(path, {method, headers: {"Content-Type": "application/json"},
                              body: body === undefined ? undefined : JSON.stringify(body)});
  const data = await r.json();
  if (!r.ok) throw new Error(data.error || r.statusText);
  return data;
}

function addTurn(t, robot) {
  const d = el("div", "turn" + (robot ? " robot" : ""));
  d.append(el("span", "who", t.speaker + " → " + (t.addressee || "?") + ": "));
  d.append(el("span", "", t.text));
  d.append(el("span", "tag", "  [" + t.dialogue_act + "]"));
  $("transcript").append(d);
  $("transcript").scrollTop = $("transcript").scrollHeight;
}

function bar(label, p) {
  const row = el("div", "bar");
  row.append(el("span", "", label));
  const track = el("div", "track"), fill = el("div", "fill");
  fill.style.width = (100 * p).toFixed(1) + "%";
  track.append(fill);
  row.append(track, el("span", "", (100 * p).toFixed(1) + "%"));
  return row;
}

function showDecision(d, robot) {
  const box = $("decision");
  box.replaceChildren();
  if (!d) return;
  const verdict = d.speak ? el("p", "speak", "Speak — " + d.leaf + " to " +
      (d.addressee === "ALL" ? "the group" : d.addressee))
                          : el("p", "silent", "Stay silent");
  box.append(verdict);
  box.append(bar("p(speak)", d.p_speak));
  box.append(el("p", "tag", "threshold " + d.threshold.toFixed(2) + " · entropy " +
      d.entropy.toFixed(3) + " nats · mutual information " + d.mutual_information.toFixed(3) +
      " nats · " + d.latency_ms.toFixed(1) + " ms"));
  box.append(el("h2", "", "Top 3 behaviours"));
  for (const t of d.top) box.append(bar(t.class, t.probability));
  if (d.addressee_class === "INDIVIDUAL")
    box.append(el("p", "tag", "addressee " + d.addressee + ": " + d.addressee_reason));
  const ex = $("explanation");
  ex.replaceChildren();
  if (d.explanation) {
    ex.append(el("pre", "", d.explanation.text));
    const det = el("details"); det.append(el("summary", "", "decision paths"));
    det.append(el("pre", "", d.explanation.paths));
    ex.append(det);
  } else {
    ex.append(el("p", "silent", "No explanation for this bundle (run hibridge surrogates)."));
  }
  $("light").className = "light" + (robot ? " speaking" : "");
  if (robot) setTimeout(() => { $("light").className = "light"; }, 1500);
}

function onMessage(msg) {
  if (msg.type === "snapshot") {
    $("transcript").replaceChildren();
    for (const t of msg.turns) addTurn(t, t.speaker === msg.robot);
    setSpeakers(msg.participants);
    showDecision(msg.last_decision, null);
  } else if (msg.type === "outcome") {
    if (msg.human) addTurn(msg.human, false);
    if (msg.robot) addTurn(msg.robot, true);
    showDecision(msg.decision, msg.robot);
  } else if (msg.type === "error") {
    showError(msg.error);
  }
}

function setSpeakers(names) {
  const sel = $("speaker"), cur = sel.value;
  sel.replaceChildren();
  for (const n of names) { const o = el("option", "", n); o.value = n; sel.append(o); }
  if (names.includes(cur)) sel.value = cur;
}

async function newSession(names) {
  showError("");
  const s = await api("POST", "/sessions", {participants: names});
  sid = s.id;
  $("sid").textContent = "(" + sid + ")";
  if (ws) ws.close();
  const proto = location.protocol === "https:" ? "wss://" : "ws://";
  ws = new WebSocket(proto + location.host + "/sessions/" + sid + "/ws");
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  ws.onclose = () => { ws = null; };
}

$("say").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const text = $("text").value.trim();
  if (!text || !sid) return;
  showError("");
  try {
    await api("POST", "/sessions/" + sid + "/utterances", {speaker: $("speaker").value, text});
    $("text").value = "";
  } catch (e) { showError(e.message); }
});

$("people").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const names = $("names").value.split(",").map((s) => s.trim()).filter(Boolean);
  try { await newSession(names); } catch (e) { showError(e.message); }
});

(async () => {
  try {
    const v = await api("GET", "/version");
    $("model").textContent = "hibridge " + v.version + " · " + (v.model.model_name || "model");
    await newSession($("names").value.split(",").map((s) => s.trim()).filter(Boolean));
  } catch (e) { showError(e.message); }
})();
