// Reconnect back-off: exponential with bounded jitter (the same policy as client/backoff.py).
//
// Attempt k (0-based) waits min(maximum, initial * factor^k) scaled by a factor drawn from
// [1 - jitter, 1]; the lower bound keeps a minimum spacing so a down server is not hammered,
// the randomness keeps a crowd of viewers from reconnecting on the same beat.

export class Backoff {
  /**
   * @param {{initial?: number, maximum?: number, factor?: number, jitter?: number,
   *          random?: () => number}} options  seconds; `random` is injectable for tests
   */
  constructor({ initial = 0.25, maximum = 10, factor = 2, jitter = 0.5, random = Math.random } = {}) {
    if (!(initial > 0) || !(maximum >= initial) || !(factor >= 1) || !(jitter >= 0 && jitter <= 1)) {
      throw new RangeError(
        `bad back-off policy: initial=${initial} maximum=${maximum} factor=${factor} jitter=${jitter}`,
      );
    }
    Object.assign(this, { initial, maximum, factor, jitter, random });
    this.attempt = 0;
  }

  /** Seconds to wait before the next attempt; advances the attempt counter. */
  next() {
    const base = Math.min(this.maximum, this.initial * this.factor ** this.attempt);
    this.attempt += 1;
    return base * (1 - this.jitter * this.random());
  }

  /** The connection came up and stayed up: start again from `initial`. */
  reset() {
    this.attempt = 0;
  }
}
