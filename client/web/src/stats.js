// Stream statistics for the HUD: rates over a sliding window, latency, frame-number gaps.
//
// Pure (no DOM, no clock of its own): every method takes the time in milliseconds so the
// browser passes performance.now() and the node tests pass whatever they like.

const WINDOW_MS = 1000;

/** A ring of event times (ms) used to count events in the last WINDOW_MS. */
class RateWindow {
  constructor(capacity = 512) {
    this.times = new Float64Array(capacity);
    this.head = 0; // next write slot
    this.size = 0;
  }

  push(nowMs) {
    this.times[this.head] = nowMs;
    this.head = (this.head + 1) % this.times.length;
    if (this.size < this.times.length) this.size += 1;
  }

  /** Events per second over the last WINDOW_MS (0 before the first event). */
  rate(nowMs) {
    let count = 0;
    const cap = this.times.length;
    for (let k = 1; k <= this.size; k += 1) {
      const t = this.times[(this.head - k + cap) % cap];
      if (nowMs - t > WINDOW_MS) break;
      count += 1;
    }
    return count * (1000 / WINDOW_MS);
  }

  clear() {
    this.head = 0;
    this.size = 0;
  }
}

export class FrameStats {
  constructor() {
    this.received = new RateWindow();
    this.rendered = new RateWindow();
    this.framesIn = 0;
    this.drops = 0;
    this.lastNumber = null;
    this.lastBytes = 0;
    this.bytesTotal = 0;
    this.latencyMs = null; // smoothed
    this.codec = '';
  }

  /**
   * A frame arrived.
   * @param {number} nowMs  local receive time, ms
   * @param {number} number the frame number the server stamped (`n`)
   * @param {number} bytes  size of the WebSocket message
   * @param {number|null} latencyMs server-send → page-receive, ms (null when unknown)
   */
  frame(nowMs, number, bytes, latencyMs = null) {
    this.received.push(nowMs);
    this.framesIn += 1;
    this.lastBytes = bytes;
    this.bytesTotal += bytes;
    const first = this.lastNumber === null;
    if (!first && number > this.lastNumber + 1) {
      this.drops += number - this.lastNumber - 1;
    }
    // number <= last: the stream restarted (a server restart); not a drop. A source change
    // comes with a status, and the app calls resetSequence() for it (PROTOCOL.md §3.7).
    this.lastNumber = number;
    // The first frame after joining is the session's held pose, deformed whenever the source
    // last sent: its age is not a latency.
    if (!first && latencyMs !== null && Number.isFinite(latencyMs)) {
      // Exponential smoothing so the HUD is readable at 30 fps.
      this.latencyMs = this.latencyMs === null ? latencyMs : 0.9 * this.latencyMs + 0.1 * latencyMs;
    }
  }

  render(nowMs) {
    this.rendered.push(nowMs);
  }

  /** The stream was re-established: frame numbering starts afresh, totals stay. */
  resetSequence() {
    this.lastNumber = null;
  }

  snapshot(nowMs) {
    return {
      framesIn: this.framesIn,
      inPerSec: this.received.rate(nowMs),
      renderedPerSec: this.rendered.rate(nowMs),
      latencyMs: this.latencyMs,
      drops: this.drops,
      bytesPerFrame: this.lastBytes,
      meanBytesPerFrame: this.framesIn ? this.bytesTotal / this.framesIn : 0,
      codec: this.codec,
    };
  }
}
