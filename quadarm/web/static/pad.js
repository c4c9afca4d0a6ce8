// A gamepad through the browser's Gamepad API, with the dead-man rule of `quadarm teleop
// --gamepad` (quadarm/gamepad.py): the robot walks only while the dead-man (LB / L1) is held,
// and only after it was pressed since the pad appeared; a pad that appears with the button
// already down does not start the robot. The buttons are those of quadarm/gamepad.toml, in the
// browser's "standard" layout (the W3C Gamepad spec's button and axis numbers).

import { shape } from "./stick.js";

export const STANDARD = {
  deadman: [4],          // LB / L1
  stand: [0],            // A / cross
  crawl: [14],           // d-pad left
  trot: [15],            // d-pad right
  estop: [1],            // B / circle
  release: [9],          // Start / Options
  height_up: [12],       // d-pad up
  height_down: [13],     // d-pad down
  sticks: { vx: [1, true], vy: [0, true], yaw_rate: [2, true] },  // [axis, inverted]
};

export const ACTIONS = ["deadman", "stand", "crawl", "trot", "estop", "release", "height_up", "height_down"];

// Follows one pad from frame to frame. frame(pad) -> {presses: [action...], command: {vx, vy,
// yaw_rate} while armed, else null}; pad null (none, or gone) disarms.
export class PadRule {
  constructor(max, deadzone, mapping = STANDARD) {
    Object.assign(this, { max, deadzone, mapping });
    this.id = null; this.armed = false; this.pressed = new Set();
  }

  frame(pad) {
    if (!pad || !pad.connected) {
      this.id = null; this.armed = false; this.pressed = new Set();
      return { presses: [], command: null };
    }
    const fresh = this.id !== `${pad.index}:${pad.id}`;
    this.id = `${pad.index}:${pad.id}`;
    const down = new Set(ACTIONS.filter((a) => this.mapping[a].some((b) => pad.buttons[b] && pad.buttons[b].pressed)));
    const presses = fresh ? [] : [...down].filter((a) => !this.pressed.has(a));
    this.pressed = down;
    if (presses.includes("deadman")) this.armed = true;
    if (!down.has("deadman")) this.armed = false;
    if (!this.armed) return { presses, command: null };
    const command = {};
    for (const [name, [axis, inverted]] of Object.entries(this.mapping.sticks)) {
      const v = shape(pad.axes[axis] || 0, this.deadzone);
      command[name] = (inverted ? -v : v) * this.max[name] + 0;
    }
    return { presses, command };
  }
}

export function firstPad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads) if (p && p.connected) return p;
  return null;
}
