// player.js — a playback clock (play/pause, scrub, speed) and its DOM wiring.
//
// The clock position is a fractional frame index advanced by
// Δt · fps · speed on every animation frame; it loops at the end. `onFrame`
// gets the integer frame to display — synchronously on seek/load, so the DOM
// is up to date without waiting for requestAnimationFrame.

export class Player {
  constructor({ onFrame = () => {}, onState = () => {} } = {}) {
    this.n = 0;
    this.fps = 120;
    this.speed = 1;
    this.pos = 0;
    this.playing = false;
    this.onFrame = onFrame;
    this.onState = onState;
    this._raf = 0;
    this._last = 0;
  }

  get frame() {
    return this.n ? Math.min(this.n - 1, Math.max(0, Math.floor(this.pos))) : 0;
  }

  load(n, fps) {
    this.n = n;
    this.fps = fps || 120;
    this.pos = 0;
    this.onFrame(this.frame);
  }

  seek(f) {
    if (!this.n) return;
    this.pos = Math.min(this.n - 1, Math.max(0, Math.round(f)));
    this.onFrame(this.frame);
  }

  setSpeed(s) {
    this.speed = s > 0 ? s : 1;
  }

  play() {
    if (this.playing || this.n < 2) return;
    this.playing = true;
    this._last = performance.now();
    this._raf = requestAnimationFrame((t) => this._tick(t));
    this.onState(true);
  }

  pause() {
    if (!this.playing) return;
    this.playing = false;
    cancelAnimationFrame(this._raf);
    this.onState(false);
  }

  toggle() {
    this.playing ? this.pause() : this.play();
  }

  _tick(now) {
    if (!this.playing) return;
    const dt = Math.min(0.1, Math.max(0, (now - this._last) / 1000)); // clamp after a stall
    this._last = now;
    this.pos += dt * this.fps * this.speed;
    if (this.pos >= this.n) this.pos %= this.n;
    this.onFrame(this.frame);
    this._raf = requestAnimationFrame((t) => this._tick(t));
  }
}

/**
 * Wire a Player to controls. Any of the elements may be omitted.
 * label(frame, n) may return the label text.
 */
export function bindControls(player, { toggle, scrub, speed, label, format }) {
  const fmt = format || ((f, n) => `frame ${f} / ${n}`);
  const setState = (playing) => {
    if (!toggle) return;
    toggle.textContent = playing ? "Pause" : "Play";
    toggle.dataset.playing = playing ? "1" : "0";
    toggle.setAttribute("aria-pressed", playing ? "true" : "false");
  };
  setState(false);
  const prevState = player.onState;
  player.onState = (p) => { setState(p); prevState(p); };
  if (toggle) toggle.addEventListener("click", () => player.toggle());
  if (scrub) {
    const onScrub = () => player.seek(Number(scrub.value));
    scrub.addEventListener("input", onScrub);
    scrub.addEventListener("change", onScrub);
  }
  if (speed) {
    speed.addEventListener("change", () => player.setSpeed(Number(speed.value)));
    player.setSpeed(Number(speed.value) || 1);
  }
  // Called by the view on every displayed frame.
  return function sync(frame) {
    if (scrub) {
      scrub.max = String(Math.max(0, player.n - 1));
      if (Number(scrub.value) !== frame) scrub.value = String(frame);
    }
    if (label) label.textContent = fmt(frame, player.n);
  };
}
