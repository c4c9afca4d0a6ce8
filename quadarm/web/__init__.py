"""`quadarm web`: a page the robot serves, to drive it from a phone or a laptop.

- `controls`: who may do what and who drives (one page of those open), the commands of the
  page that drives (through quadarm.teleop's `Commander`, the one place a `TeleopState` becomes
  bus commands), the watchdog that stops the robot when that page goes silent;
- `status`: what the page shows, gathered from the bus (targets, leg states, events, estop);
- `server`: the HTTP and WebSocket server (aiohttp), the login of the locked bus, TLS;
- `static/`: the page, plain JavaScript modules served as they are (no build step).
"""
