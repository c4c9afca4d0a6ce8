// The page: one WebSocket to `quadarm web`. While the stick is held (a finger on the joystick,
// or the gamepad's dead-man) it sends the command 20 times a second; letting go sends a stop at
// once, and so does the page going hidden or being closed. The server stops the robot when this
// page goes quiet (quadarm/web/controls.py): nothing here has to be trusted for that.

import { bindJoystick, commandOf } from "./stick.js";
import { PadRule, firstPad } from "./pad.js";
import { showStatus, TopView } from "./view.js";

const $ = (id) => document.getElementById(id);
const BURST_MS = 500;  // a gait or height change with the stick at rest is sent this long (the planner takes a stream)

let ws = null, cfg = null, token = null, rights = [];
let gait = "trot", height = null, stickMode = "turn";
let touch = null;            // the finger's stick while it is down
let burstUntil = 0;          // send the resting command until then
let sending = false;         // the last thing sent was a command (not a stop)
let view = null, pad = null, timer = null;

function askLogin() { if (!$("login").open) $("login").showModal(); $("token").focus(); }
function send(obj) { if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj)); }
function say(text) { $("said").textContent = text || ""; }

function current() {
  const p = pad ? pad.frame(firstPad()) : { presses: [], command: null };
  for (const a of p.presses) {
    if (a === "estop") send({ t: "estop" });
    else if (a === "release") send({ t: "release" });
    else if (["stand", "crawl", "trot"].includes(a)) setGait(a);
    else if (a === "height_up" || a === "height_down") {
      const h = (height ?? cfg.height.start) + (a === "height_up" ? 1 : -1) * cfg.height.step;
      setHeight(Math.min(cfg.height.hi, Math.max(cfg.height.lo, h)));
    }
  }
  if (touch) return commandOf(touch, stickMode, cfg.max, cfg.deadzone);
  if (p.command) return p.command;
  if (performance.now() < burstUntil) return { vx: 0, vy: 0, yaw_rate: 0 };
  return null;
}

function tick() {
  if (!cfg || document.hidden) return;
  const c = current();
  if (c) {
    send({ t: "cmd", ...c, gait, height });
    sending = true;
  } else if (sending) {
    send({ t: "stop" });
    sending = false;
  }
}

function stopNow() {
  touch = null;
  burstUntil = 0;
  if (sending) { send({ t: "stop" }); sending = false; }
}

function setGait(g) {
  gait = g;
  for (const b of document.querySelectorAll("[data-gait]")) b.classList.toggle("on", b.dataset.gait === g);
  burstUntil = performance.now() + BURST_MS;
}

function setHeight(h) {
  height = h;
  $("height").value = h;
  $("height-out").textContent = `${Math.round(h)} mm`;
  burstUntil = performance.now() + BURST_MS;
}

function setStickMode(mode) {
  stickMode = mode;
  $("mode-turn").classList.toggle("on", mode === "turn");
  $("mode-side").classList.toggle("on", mode === "side");
}

function hello(msg) {
  cfg = msg.config;
  rights = msg.rights;
  document.body.dataset.page = msg.page;
  $("robot").textContent = cfg.namespace ? `${cfg.robot} · ${cfg.namespace}` : cfg.robot;
  const h = $("height");
  Object.assign(h, { min: Math.ceil(cfg.height.lo), max: Math.floor(cfg.height.hi), step: 1 });  // whole mm
  if (height === null) { h.value = cfg.height.start; $("height-out").textContent = `${Math.round(cfg.height.start)} mm`; }
  view = new TopView($("topview"), cfg.outline);
  pad = new PadRule(cfg.max, cfg.deadzone);
  document.body.classList.toggle("may-drive", rights.includes("drive"));
  $("release").disabled = !rights.includes("release");
  $("estop").disabled = !rights.includes("estop");
  clearInterval(timer);
  timer = setInterval(tick, 1000 / cfg.rate_hz);
  send({ t: "visible", v: !document.hidden });
}

function status(s) {
  showStatus(s);
  if (view) view.show(s);
  const drives = s.driver === "you";
  document.body.classList.toggle("driving", drives);
  const d = $("driver");
  if (!rights.includes("drive")) d.textContent = "You watch: this page may stop the robot, not drive it.";
  else if (drives) d.textContent = "You drive.";
  else if (s.driver) d.textContent = `You do not drive: ${s.driver} does.`;
  else d.textContent = "Nobody drives.";
  $("joystick").classList.toggle("off", !drives);
  if (!drives && touch) stopNow();
  say(s.note);
}

function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
  ws = new WebSocket(url);
  $("link").textContent = "connecting";
  ws.onopen = () => { $("link").textContent = "online"; $("link").className = "pill ok"; };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.t === "login") {
      if (token) send({ t: "login", token });
      else askLogin();
    } else if (msg.t === "denied") {
      token = null;
      $("login-said").textContent = msg.why;
      askLogin();
    } else if (msg.t === "hello") {
      $("login").close();
      hello(msg);
    } else if (msg.t === "status") status(msg);
    else if (msg.t === "said") say(msg.text);
  };
  ws.onclose = () => {
    clearInterval(timer);
    touch = null; sending = false; cfg = null;
    $("link").textContent = "offline"; $("link").className = "pill warn";
    $("joystick").classList.add("off");
    setTimeout(connect, 1000);
  };
}

const stick = bindJoystick($("joystick"), $("knob"), (s) => { touch = s; tick(); }, () => stopNow());
for (const b of document.querySelectorAll("[data-gait]")) b.addEventListener("click", () => setGait(b.dataset.gait));
$("height").addEventListener("input", (ev) => setHeight(Number(ev.target.value)));
$("mode-turn").addEventListener("click", () => setStickMode("turn"));
$("mode-side").addEventListener("click", () => setStickMode("side"));
$("estop").addEventListener("click", () => send({ t: "estop" }));
$("estop").addEventListener("pointerdown", () => send({ t: "estop" }));  // at the touch, not at the lift
$("release").addEventListener("click", () => send({ t: "release" }));
$("login-form").addEventListener("submit", () => {
  token = $("token").value;
  $("login-said").textContent = "";
  send({ t: "login", token });  // (a socket closed after a wrong one comes back by itself, and sends it)
});
document.addEventListener("visibilitychange", () => {
  if (document.hidden) { stick.drop(); stopNow(); }
  send({ t: "visible", v: !document.hidden });
});
window.addEventListener("pagehide", () => { stopNow(); if (ws) ws.close(); });
connect();
