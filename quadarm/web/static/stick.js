// The stick: values -1..1 (x to the right, y up), from a finger on the joystick or a gamepad,
// and the velocity command they mean. The shaping is quadarm/gamepad.py's `shape`: the deadzone
// taken out, the rest rescaled, in 5 % steps (a finger trembling is not a new command each frame).

export const STEPS = 20;

export function shape(v, deadzone) {
  const a = Math.abs(v);
  if (a <= deadzone) return 0;
  const s = Math.round(Math.min(1, (a - deadzone) / (1 - deadzone)) * STEPS) / STEPS;
  return v < 0 ? -s : s;
}

// A point dx, dy pixels from the pad's centre (screen y down), radius r: the stick, inside the circle.
export function stickAt(dx, dy, r) {
  let x = dx / r, y = -dy / r;
  const n = Math.hypot(x, y);
  if (n > 1) { x /= n; y /= n; }
  return { x, y };
}

// The command of a stick: up is forward (+vx); right turns clockwise (-yaw_rate) or, in
// "side" mode, moves to the right (-vy).
export function commandOf(stick, mode, max, deadzone) {
  const x = shape(stick.x, deadzone), y = shape(stick.y, deadzone);
  return {
    vx: y * max.vx,
    vy: mode === "side" ? -x * max.vy : 0,
    yaw_rate: mode === "side" ? 0 : -x * max.yaw_rate,
  };
}

// A finger (or a mouse) on the pad element: onMove(stick) while it is down, onRelease() when it
// lifts, leaves or is cancelled (a call, a scroll the browser took over).
export function bindJoystick(pad, knob, onMove, onRelease) {
  let pointer = null;
  const place = (ev) => {
    const b = pad.getBoundingClientRect();
    const r = b.width / 2;
    const s = stickAt(ev.clientX - (b.left + r), ev.clientY - (b.top + b.height / 2), r * 0.8);
    knob.style.transform = `translate(${s.x * r * 0.8}px, ${-s.y * r * 0.8}px)`;
    onMove(s);
  };
  const up = (ev) => {
    if (pointer === null || ev.pointerId !== pointer) return;
    pointer = null;
    pad.classList.remove("held");
    knob.style.transform = "";
    onRelease();
  };
  pad.addEventListener("pointerdown", (ev) => {
    if (pointer !== null || pad.classList.contains("off")) return;
    pointer = ev.pointerId;
    pad.setPointerCapture(ev.pointerId);
    pad.classList.add("held");
    place(ev);
    ev.preventDefault();
  });
  pad.addEventListener("pointermove", (ev) => { if (ev.pointerId === pointer) place(ev); });
  for (const kind of ["pointerup", "pointercancel", "lostpointercapture"]) pad.addEventListener(kind, up);
  return { held: () => pointer !== null, drop: () => { if (pointer !== null) up({ pointerId: pointer }); } };
}
