// hibridge live page: no build step, no external resources.
"use strict";
const $ = (id) => document.getElementById(id);
// With `hibridge serve --token`, open the page as /?token=TOKEN: it sends the token on every
// request (Authorization header) and on its socket (query parameter).
const TOKEN = new URLSearchParams(location.search || "").get("token");
let sid = null, ws = null, explains = false, explainReason = null, people = [];

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

function showError(msg) { $("err").textContent = msg || ""; }

async function api(method, path, body) {
  const headers = {"Content-Type": "application/json"};
  if (TOKEN) headers["Authorization"] = "Bearer " + TOKEN;
  let r;
  try {
    r = await fetch(path, {method, headers,
                           body: body === undefined ? undefined : JSON.stringify(body)});
  } catch (e) {  // no answer at all: say so, not just the browser's "Failed to fetch"
    throw new Error("Could not reach the server (" + e.message + "); is hibridge serve " +
                    "still running?");
  }
  let data = {};
  try { data = await r.json(); } catch (e) { data = {}; }
  // a proxy's error page has no {"error"}; HTTP/2 has no statusText: the status says it
  if (!r.ok) throw new Error(data.error || ("HTTP " + r.status + " " + (r.statusText || "")).trim());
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

function pct(p) { return (100 * p).toFixed(1) + "%"; }

function bar(label, p, cls) {
  const row = el("div", "bar" + (cls ? " " + cls : ""));
  row.append(el("span", "label", label.replace("|", "|\u200b")));  // may wrap after |
  const track = el("div", "track"), fill = el("div", "fill");
  fill.style.width = pct(p);
  track.append(fill);
  row.append(track, el("span", "value", pct(p)));
  return row;
}

function addressee(d) { return d.addressee === "ALL" ? "the group" : d.addressee; }

function explanationNotice() {
  return explains ? "Explanations appear with the first decision."
                  : "No explanation for this bundle: " +
                    (explainReason || "it has no surrogate trees (run hibridge surrogates).");
}

function showDecision(d, robot) {
  const box = $("decision"), ex = $("explanation");
  box.replaceChildren();
  ex.replaceChildren();
  if (!d) {
    box.append(el("p", "silent", "No decision yet: type an utterance."));
    ex.append(el("p", "silent", explanationNotice()));
    return;
  }
  box.append(d.speak ? el("p", "speak", "Speak — " + d.leaf + " to " + addressee(d))
                     : el("p", "silent", "Stay silent"));
  box.append(bar("p(speak)", d.p_speak, "speak"));
  box.append(el("p", "tag", "threshold " + d.threshold.toFixed(2) + " · entropy " +
      d.entropy.toFixed(3) + " nats · mutual information " + d.mutual_information.toFixed(3) +
      " nats · " + d.latency_ms.toFixed(1) + " ms"));
  box.append(el("h2", "", "Top 3 behaviours"));
  for (const t of d.top) box.append(bar(t.class, t.probability));
  box.append(el("p", "tag", "addressee " + addressee(d) + ": " + d.addressee_reason));
  if (d.explanation) {
    ex.append(el("pre", "", d.explanation.person || d.explanation.text));
    const det = el("details");
    det.append(el("summary", "", "for experts: the paper's format and the decision paths"));
    if (d.explanation.person) det.append(el("pre", "", d.explanation.text));
    det.append(el("pre", "", d.explanation.paths));
    ex.append(det);
  } else {
    ex.append(el("p", "silent", explains ? "This decision has no explanation."
                                        : explanationNotice()));
  }
  $("light").className = "light" + (robot ? " speaking" : "");
  if (robot) setTimeout(() => { $("light").className = "light"; }, 1500);
}

function addHistory(d) {
  if (!d) return;
  const text = "after turn " + d.after_turn + ": " +
      (d.speak ? "speak — " + d.leaf + " to " + addressee(d) : "stay silent") +
      " (p(speak) " + pct(d.p_speak) + ", top " + d.top[0].class + " " +
      pct(d.top[0].probability) + ")";
  const li = el("li", d.speak ? "speak" : "silent", text);
  $("history").prepend(li);
}

// Why an LLM was not used for this turn (the offline default stood in): shown, not hidden.
function showNotes(msg) {
  const notes = $("notes");
  notes.replaceChildren();
  const heard = msg.human && msg.human.perception && msg.human.perception.fallback_reason;
  const said = msg.robot && msg.robot.fallback_reason;
  if (heard) notes.append(el("p", "", "Perception: " + heard));
  if (said) notes.append(el("p", "", "Robot's words: " + said));
}

function setSpeakers(names) {
  people = names.slice();
  const list = $("people-list");
  list.replaceChildren();
  for (const n of names) { const o = el("option", "", n); o.value = n; list.append(o); }
  if (!$("speaker").value && names.length) $("speaker").value = names[0];
}

function onMessage(msg) {
  if (msg.type === "snapshot") {
    $("transcript").replaceChildren();
    $("history").replaceChildren();
    $("notes").replaceChildren();
    for (const t of (msg.turns || [])) addTurn(t, t.speaker === msg.robot);
    if (typeof msg.explanations === "boolean") {
      explains = msg.explanations; explainReason = msg.explain_reason;
    }
    setSpeakers(msg.participants || []);
    for (const d of (msg.history || [])) addHistory(d);
    showDecision(msg.last_decision, null);
  } else if (msg.type === "outcome") {
    if (msg.human) {
      addTurn(msg.human, false);
      if (!people.includes(msg.human.speaker)) setSpeakers([...people, msg.human.speaker]);
    }
    if (msg.robot) addTurn(msg.robot, true);
    if (msg.decision) { showDecision(msg.decision, msg.robot); addHistory(msg.decision); }
    showNotes(msg);
  } else if (msg.type === "error") {
    showError(msg.error);
  }
}

// The session id lives in the URL's fragment (#session=ID; never sent to the server), so a
// reload resumes the same durable session instead of starting a new one.
function sessionInUrl() {
  return new URLSearchParams((location.hash || "").slice(1)).get("session");
}

let retry = 0, retryTimer = null;

function connect() {
  if (retryTimer) { clearTimeout(retryTimer); retryTimer = null; }
  if (ws) { ws.onclose = null; ws.close(); ws = null; }
  const proto = location.protocol === "https:" ? "wss://" : "ws://";
  const q = TOKEN ? "?token=" + encodeURIComponent(TOKEN) : "";
  const mine = sid;
  const sock = new WebSocket(proto + location.host + "/sessions/" + encodeURIComponent(mine) +
                             "/ws" + q);
  ws = sock;
  sock.onopen = () => { retry = 0; $("conn").textContent = ""; };
  sock.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  sock.onclose = (ev) => {
    if (ws !== sock || sid !== mine) return;
    ws = null;
    if (ev.code === 4404 || ev.code === 4410) {  // the session is gone (expired or evicted)
      $("conn").textContent = "This session has ended (" + (ev.reason || "not found") +
          "). Start a new one below.";
      return;
    }
    if (ev.code === 4401 || ev.code === 4403) {
      $("conn").textContent = "The server refused the live connection: " +
          (ev.reason || "forbidden") + ".";
      return;
    }
    const wait = Math.min(10000, 1000 * 2 ** retry++);
    $("conn").textContent = "Disconnected from the server; reconnecting in " +
        Math.round(wait / 1000) + " s…";
    retryTimer = setTimeout(connect, wait);
  };
}

function show(s) {
  sid = s.id;
  $("sid").textContent = "(" + sid + ")";
  history.replaceState(null, "", location.pathname + location.search +
                       "#session=" + encodeURIComponent(sid));
  onMessage({type: "snapshot", ...s});
  connect();
}

async function newSession(names) {
  showError("");
  // the field starts with the server's names; emptied, it declares nobody (people join as
  // they speak), as the API's "participants": [] does
  const s = await api("POST", "/sessions", {participants: names});
  $("speaker").value = "";
  $("conn").textContent = "";
  show(s);
}

async function resume(id) {
  try {
    show(await api("GET", "/sessions/" + encodeURIComponent(id)));
    return true;
  } catch (e) {
    $("conn").textContent = "Session " + id + " is no longer on the server (" + e.message +
        "); started a new one.";
    return false;
  }
}

$("say").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const text = $("text").value.trim(), speaker = $("speaker").value.trim();
  if (!text || !speaker) return;
  if (!sid) { showError("There is no session yet: start one with New session."); return; }
  showError("");
  try {
    await api("POST", "/sessions/" + sid + "/utterances", {speaker, text});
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
    explains = !!v.explanations; explainReason = v.explain_reason || null;
    $("names").value = (v.participants || []).join(",");
    const id = sessionInUrl();
    if (!(id && await resume(id))) await newSession(v.participants || []);
  } catch (e) { showError(e.message); }
})();
