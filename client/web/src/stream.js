// WebSocket connections to the server (protocol v1): a viewer that reconnects with back-off,
// and a source that sends FAP frames. Messages are msgpack maps with a "type" key.

import { Backoff } from './backoff.js';
import { SUBPROTOCOL, PROTOCOL_VERSION, encodeMessage, decodeMessage } from './wire.js';

/** ws:// or wss:// URL for `path` on the page's own server. */
export function wsUrl(path, base = window.location) {
  const scheme = base.protocol === 'https:' ? 'wss:' : 'ws:';
  return `${scheme}//${base.host}${path}`;
}

/**
 * Close codes after which reconnecting with the same hello cannot help (PROTOCOL.md §5):
 * protocol, data and policy faults, a message over the limit, and the 4000–4999 application
 * codes, which clients treat like 1008.
 */
const FATAL_CLOSE_CODES = new Set([1002, 1003, 1007, 1008, 1009]);

export function isFatalClose(code) {
  return FATAL_CLOSE_CODES.has(code) || (code >= 4000 && code <= 4999);
}

/**
 * Close a socket for a protocol fault the page found (1002, 1007 …). Browsers let a script
 * send only 1000 or 3000–4999 (`close(1002)` throws), so the code goes as 4000 + (code − 1000):
 * 4002, 4007 — application codes, fatal like the fault itself (PROTOCOL.md §5).
 */
export function closeForFault(ws, code, reason) {
  if (ws) ws.close(4000 + (code - 1000), reason.slice(0, 120));
}

/**
 * How long an accepted link must hold before its loss counts as a fresh failure rather than
 * one more refused attempt. A full server accepts the hello (mesh_info) and then closes with
 * 1013 within milliseconds, so acceptance alone must not reset the back-off.
 */
export const STABLE_LINK_MS = 5000;

/** WebSocket.OPEN, spelled out so that the module also loads where WebSocket is not global. */
const OPEN = 1;

class ReconnectingSocket {
  /**
   * @param {string} url
   * @param {{backoff?: Backoff, onState?: (state: string, detail: string) => void,
   *          connect?: (url: string, protocol: string) => WebSocket, now?: () => number}} options
   *   `connect` and `now` (milliseconds) are injectable for tests
   */
  constructor(
    url,
    { backoff = new Backoff(), onState = () => {}, connect = (u, p) => new WebSocket(u, p), now = () => performance.now() } = {},
  ) {
    this.url = url;
    this.backoff = backoff;
    this.onState = onState;
    this.connect = connect;
    this.now = now;
    this.acceptedAt = null; // when the server accepted the current connection's hello
    this.carried = false; // whether the current connection delivered a frame
    this.ws = null;
    this.timer = null;
    this.stopped = true;
    this.state = 'offline';
    this.detail = '';
    this.lastClose = null;
  }

  start() {
    this.stopped = false;
    this.open();
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    this.timer = null;
    if (this.ws) {
      const ws = this.ws;
      this.ws = null;
      try {
        if (ws.readyState === OPEN) ws.send(encodeMessage({ type: 'bye', reason: 'page closed the stream' }));
      } catch { /* the socket is going anyway */ }
      ws.close(1000);
    }
    this.setState('offline');
  }

  setState(state, detail = '') {
    this.state = state;
    this.detail = detail;
    this.onState(state, detail);
  }

  open() {
    const ws = this.connect(this.url, SUBPROTOCOL);
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    this.acceptedAt = null;
    this.carried = false;
    this.setState('connecting');
    ws.onopen = () => {
      if (ws.protocol !== SUBPROTOCOL) {
        closeForFault(ws, 1002, 'subprotocol not agreed');
        return;
      }
      ws.send(encodeMessage(this.hello()));
    };
    ws.onmessage = (event) => {
      if (this.ws !== ws) return; // stopped or replaced: its late messages belong to nobody
      if (typeof event.data === 'string') return; // v1 is binary-only; the server never sends text
      const bytes = new Uint8Array(event.data);
      let msg;
      try {
        msg = decodeMessage(bytes);
      } catch (err) {
        console.warn(`facecast: undecodable message (${err.message})`);
        closeForFault(ws, 1007, 'bad msgpack');
        return;
      }
      this.handle(msg, bytes);
    };
    ws.onclose = (event) => {
      if (this.ws !== ws) return; // stopped or replaced
      this.ws = null;
      this.lastClose = { code: event.code, reason: event.reason };
      if (this.proven()) this.backoff.reset();
      this.closed(event);
      if (this.stopped) return;
      if (isFatalClose(event.code)) {
        this.setState('failed', `${event.code} ${event.reason}`);
        return;
      }
      const delay = this.backoff.next();
      this.setState('retrying', `${event.code || ''} ${event.reason || 'connection lost'}; retry in ${delay.toFixed(1)} s`);
      this.timer = setTimeout(() => this.open(), delay * 1000);
    };
    ws.onerror = () => { /* onclose follows with the code */ };
  }

  send(msg) {
    if (!this.ws || this.ws.readyState !== OPEN) return false;
    this.ws.send(encodeMessage(msg));
    return true;
  }

  /** The server accepted the hello. Whether the back-off starts afresh is decided at the loss. */
  established() {
    this.acceptedAt = this.now();
    this.setState('live');
  }

  /** The connection delivered a frame: the server is really serving us. */
  carriedFrame() {
    this.carried = true;
  }

  /** The link that just ended was a working one (frames, or accepted and held for a while). */
  proven() {
    if (this.acceptedAt === null) return false;
    return this.carried || this.now() - this.acceptedAt >= STABLE_LINK_MS;
  }

  closed() {}
}

/**
 * A viewer: hello {role: viewer}; receives mesh_info, then delta frames (or, in compact mode,
 * one operator and fap frames), status and error.
 */
export class ViewerStream extends ReconnectingSocket {
  /**
   * @param {string} url ws URL of /ws/viewer
   * @param {{session: string, mesh?: string|null, codec?: string, compact?: boolean,
   *          token?: string|null}} hello
   * @param {object} handlers onMeshInfo, onOperator, onDelta(msg, bytes), onFap(msg, bytes),
   *   onStatus, onError, onState(state, detail)
   */
  constructor(url, hello, handlers, options = {}) {
    super(url, { ...options, onState: handlers.onState });
    this.params = hello;
    this.handlers = handlers;
    this.info = null;
  }

  hello() {
    const { session, mesh = null, codec = 'q16z', compact = false, token = null } = this.params;
    const msg = { type: 'hello', role: 'viewer', v: PROTOCOL_VERSION, session, codec, compact };
    if (mesh) msg.mesh = mesh;
    if (token) msg.token = token;
    return msg;
  }

  handle(msg, bytes) {
    const h = this.handlers;
    switch (msg.type) {
      case 'mesh_info': {
        // mesh_info must answer the hello (PROTOCOL.md §4): a delta viewer told "compact"
        // would wait for deltas forever, one given another codec could not decode a frame.
        const { codec = 'q16z', compact = false } = this.params;
        if (Boolean(msg.compact) !== compact) {
          closeForFault(this.ws, 1002, `mesh_info.compact ${Boolean(msg.compact)} does not answer hello.compact ${compact}`);
          return;
        }
        if (!compact && msg.codec !== codec) {
          closeForFault(this.ws, 1007, `mesh_info codec ${msg.codec} is not the ${codec} asked for`);
          return;
        }
        this.info = msg;
        this.established();
        h.onMeshInfo?.(msg);
        break;
      }
      case 'operator':
        h.onOperator?.(msg);
        break;
      case 'delta':
        this.carriedFrame();
        h.onDelta?.(msg, bytes);
        break;
      case 'fap':
        this.carriedFrame();
        h.onFap?.(msg, bytes);
        break;
      case 'status':
        h.onStatus?.(msg);
        break;
      case 'error':
        h.onError?.(msg);
        break;
      case 'bye':
        break;
      default:
        console.warn(`facecast: ignoring unexpected ${msg.type} message`);
    }
  }
}

/** A source: hello {role: source}; after welcome it may send fap frames. */
export class SourceStream extends ReconnectingSocket {
  /**
   * @param {string} url ws URL of /ws/source
   * @param {{session: string, fps: number, token?: string|null}} hello
   * @param {object} handlers onWelcome, onStatus, onError, onState
   */
  constructor(url, hello, handlers, options = {}) {
    super(url, { ...options, onState: handlers.onState });
    this.params = hello;
    this.handlers = handlers;
    this.welcome = null;
  }

  hello() {
    const { session, fps, token = null } = this.params;
    const msg = { type: 'hello', role: 'source', v: PROTOCOL_VERSION, session, fps };
    if (token) msg.token = token;
    return msg;
  }

  get ready() {
    return this.welcome !== null && this.ws !== null && this.ws.readyState === OPEN;
  }

  handle(msg) {
    const h = this.handlers;
    switch (msg.type) {
      case 'welcome':
        this.welcome = msg;
        this.established();
        h.onWelcome?.(msg);
        break;
      case 'status':
        h.onStatus?.(msg);
        break;
      case 'error':
        h.onError?.(msg);
        break;
      default:
        break;
    }
  }

  closed() {
    this.welcome = null;
  }

  /** Send one frame {n, t, f, vis?, exp?}; false when not connected. */
  sendFrame(frame) {
    if (!this.ready) return false;
    return this.send({ type: 'fap', ...frame });
  }
}
