// What the page shows of the robot: the status strip and the top view of the feet.

const LEGS = ["fl", "fr", "rl", "rr"];
const RING = ["fl", "fr", "rr", "rl"];  // the feet around the body, for the support polygon
const SVG = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);

function fixed(v, digits) { return (Math.abs(v) < 0.5 * 10 ** -digits ? 0 : v).toFixed(digits); }

export function showStatus(s) {
  $("mode").textContent = s.planner ? s.mode : "no planner";
  $("mode").className = "pill " + (s.planner ? `mode-${s.mode}` : "warn");
  $("gait").textContent = s.gait || "";
  const [vx, vy, yaw] = s.velocity || [0, 0, 0];
  $("vx").textContent = `${fixed(vx, 0)} mm/s`;
  $("vy").textContent = `${fixed(vy, 0)} mm/s`;
  $("yaw").textContent = `${fixed(yaw, 2)} rad/s`;
  const crawl = s.gait === "crawl" && s.margin_mm !== null && s.margin_mm !== undefined;
  $("margin-box").hidden = !crawl;
  if (crawl) $("margin").textContent = `${fixed(s.margin_mm, 1)} mm`;

  const legs = $("legs");
  legs.replaceChildren(...LEGS.map((n) => {
    const st = (s.legs || {})[n];
    const el = document.createElement("span");
    el.className = "leg " + (st ? `leg-${st.status}` : "leg-none");
    el.textContent = `${n} ${st ? st.status : "—"}`;
    el.title = st && st.reason ? st.reason : "";
    el.dataset.leg = n;
    return el;
  }));
  const events = $("events");
  events.replaceChildren(...(s.events || []).slice().reverse().map((e) => {
    const li = document.createElement("li");
    li.className = `ev-${e.level}`;
    li.textContent = `${e.source}: ${e.message}`;
    return li;
  }));
  document.body.classList.toggle("estopped", !!s.estop);
  $("release").hidden = !s.estop;
  $("estop").textContent = s.estop ? "ESTOP ENGAGED" : "STOP";
  $("estop").title = s.estop ? `${s.estop.source}: ${s.estop.reason}` : "every leg holds where it is";
}

function el(kind, attrs, parent) {
  const e = document.createElementNS(SVG, kind);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

// The body frame (mm: x forward, y left) on the screen: forward is up, left is left.
const screen = ([x, y]) => [-y, -x];

export class TopView {
  constructor(svg, outline) {
    this.svg = svg;
    const [x0, y0, x1, y1] = outline.box;
    const feet = Object.values(outline.stance);
    const reach = Math.max(...feet.map(([x, y]) => Math.max(Math.abs(x), Math.abs(y)))) + 35;
    svg.setAttribute("viewBox", `${-reach} ${-reach} ${2 * reach} ${2 * reach}`);
    svg.replaceChildren();
    const [ax, ay] = screen([x1, y1]), [bx, by] = screen([x0, y0]);
    el("rect", { x: Math.min(ax, bx), y: Math.min(ay, by), width: Math.abs(bx - ax), height: Math.abs(by - ay),
                 rx: 6, class: "body" }, svg);
    const [nx, ny] = screen([x1 - 8, 0]);
    el("path", { d: `M ${nx - 7} ${ny + 6} L ${nx} ${ny - 4} L ${nx + 7} ${ny + 6}`, class: "nose" }, svg);
    this.polygon = el("polygon", { class: "support" }, svg);
    this.legs = {}; this.feet = {};
    for (const n of LEGS) {
      const [mx, my] = screen(outline.mounts[n]);
      this.legs[n] = el("line", { x1: mx, y1: my, x2: mx, y2: my, class: "leg" }, svg);
      this.feet[n] = el("circle", { r: 7, cx: mx, cy: my, class: "foot" }, svg);
      this.legs[n].dataset.mount = `${mx},${my}`;
    }
    this.com = el("circle", { r: 5, class: "com" }, svg);
  }

  show(s) {
    if (!s.feet) return;
    const pts = [];
    for (const n of LEGS) {
      const [x, y] = screen(s.feet[n]);
      this.feet[n].setAttribute("cx", x); this.feet[n].setAttribute("cy", y);
      this.feet[n].classList.toggle("air", !s.contact[n]);
      this.legs[n].setAttribute("x2", x); this.legs[n].setAttribute("y2", y);
    }
    for (const n of RING) if (s.contact[n]) pts.push(screen(s.feet[n]).join(","));
    this.polygon.setAttribute("points", pts.join(" "));
    const [cx, cy] = screen(s.com);
    this.com.setAttribute("cx", cx); this.com.setAttribute("cy", cy);
  }
}
