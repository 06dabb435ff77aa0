// facecast protocol v1 in JavaScript: the mirror of protocol/messages.py, protocol/wire.py and protocol/codecs.py.
// PROTOCOL.md is the normative text; the golden vectors in tests/vectors/ are decoded by both.
//
// Messages are plain objects with the wire keys ({type: 'delta', n, t_src, t_srv, codec, d}).
// decodeMessage() validates them like the Python decoder (unknown keys ignored, unknown types and
// bad fields rejected with a WireError carrying the WebSocket close code); the FAP map `f` comes
// back as a Map<number, number> because its keys are msgpack integers.
//
// Delta payloads: decodeDeltas() is async because q16z inflates through the browser's native
// DecompressionStream('deflate'); f32/q16 also have a synchronous decodeDeltasSync().

import { encode as msgpackEncode, decode as msgpackDecode } from '@msgpack/msgpack';

export const SUBPROTOCOL = 'facecast.v1';
export const PROTOCOL_VERSION = 1;
export const CODECS = Object.freeze(['f32', 'q16', 'q16z']);
export const NUM_FAPS = 68;
export const MAX_FAP_VALUE = 2 ** 20;
export const MAX_FPS = 240;
export const Q16_MAX = 32767;

/** WebSocket close codes used by protocol v1 (the table in PROTOCOL.md). */
export const CLOSE_CODES = Object.freeze({
  normal: 1000,
  going_away: 1001,
  wrong_state: 1002,
  unknown_type: 1002,
  bad_version: 1002,
  text_frame: 1003,
  bad_msgpack: 1007,
  bad_field: 1007,
  bad_payload: 1007,
  auth: 1008,
  rate: 1008,
  too_big: 1009,
  internal: 1011,
  try_again: 1013,
});

export class WireError extends Error {
  /**
   * @param {string} message
   * @param {number} closeCode WebSocket close code
   * @param {string|null} field offending message field
   */
  constructor(message, closeCode = 1002, field = null) {
    super(field ? `${field}: ${message}` : message);
    this.name = 'WireError';
    this.closeCode = closeCode;
    this.field = field;
  }
}

export class CodecError extends WireError {
  constructor(message) {
    super(message, CLOSE_CODES.bad_payload, 'd');
    this.name = 'CodecError';
  }
}

const SESSION_RE = /^[A-Za-z0-9_.-]{1,64}$/;
const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

// --- field checks (the same rules as protocol/validators.py) ---------------------------------
function bad(message, field) {
  return new WireError(message, CLOSE_CODES.bad_field, field);
}

function need(obj, key) {
  if (!(key in obj) || obj[key] === undefined) throw bad('required key is missing', key);
  return obj[key];
}

function isNumber(v) {
  return (typeof v === 'number' || typeof v === 'bigint') && Number.isFinite(Number(v));
}

function int(v, field, lo, hi) {
  if (typeof v === 'bigint') v = Number(v);
  if (typeof v !== 'number' || !Number.isInteger(v)) throw bad(`expected an integer, got ${typeof v}`, field);
  if (v < lo || v > hi) throw bad(`${v} is out of range ${lo}..${hi}`, field);
  return v;
}

function num(v, field, lo = -Infinity, hi = Infinity, openLo = false) {
  if (!isNumber(v)) throw bad(`expected a finite number, got ${v}`, field);
  v = Number(v);
  if (v < lo || v > hi || (openLo && v === lo)) throw bad(`${v} is out of range`, field);
  return v;
}

function bool(v, field) {
  if (typeof v !== 'boolean') throw bad(`expected true/false, got ${typeof v}`, field);
  return v;
}

function text(v, field, limit = 1024) {
  if (typeof v !== 'string') throw bad(`expected a string, got ${typeof v}`, field);
  if (v.length > limit) throw bad(`${v.length} characters, at most ${limit}`, field);
  return v;
}

function ident(v, field) {
  text(v, field, 64);
  if (!SESSION_RE.test(v)) throw bad(`${JSON.stringify(v)} is not 1..64 of [A-Za-z0-9_.-]`, field);
  return v;
}

function optional(obj, key, check, ...args) {
  const v = obj[key];
  return v === undefined || v === null ? null : check(v, key, ...args);
}

function codec(v, field = 'codec') {
  if (!CODECS.includes(v)) throw bad(`${JSON.stringify(v)} is not a codec (f32, q16, q16z)`, field);
  return v;
}

function bin(v, field) {
  if (!(v instanceof Uint8Array)) throw bad('expected binary data', field);
  return v;
}

function version(v) {
  int(v, 'v', -(2 ** 53), 2 ** 53);
  if (v !== PROTOCOL_VERSION) {
    throw new WireError(`protocol version ${v} is not supported; this peer speaks v1`, CLOSE_CODES.bad_version, 'v');
  }
  return v;
}

function intList(v, field, count, highs) {
  if (!Array.isArray(v) || v.length !== count) throw bad(`expected a list of ${count} integers`, field);
  return v.map((x, i) => int(x, field, 0, highs[i]));
}

const VIS_HIGH = [14, 14, 63, 1];
const EXP_HIGH = [6, 63, 6, 63, 1, 1];

function fapMap(f) {
  const out = new Map();
  const entries = f instanceof Map ? f.entries() : Object.entries(f);
  for (const [key, value] of entries) {
    const n = typeof key === 'string' && /^\d+$/.test(key) ? Number(key) : key;
    int(n, 'f', 3, NUM_FAPS);
    out.set(n, num(value, `f.${n}`, -MAX_FAP_VALUE, MAX_FAP_VALUE));
  }
  return out;
}

/**
 * Validate a decoded wire object; returns it normalised (f as Map, numbers as numbers).
 * @param {object} obj
 */
export function validateMessage(obj) {
  if (obj === null || typeof obj !== 'object' || Array.isArray(obj) || obj instanceof Uint8Array) {
    throw new WireError('a message is a msgpack map', CLOSE_CODES.bad_msgpack);
  }
  const type = obj.type;
  if (typeof type !== 'string') throw bad('required string key is missing', 'type');
  const m = { type };
  switch (type) {
    case 'hello': {
      const role = need(obj, 'role');
      m.role = role;
      m.v = version(need(obj, 'v'));
      m.session = ident(need(obj, 'session'), 'session');
      m.token = optional(obj, 'token', text, 256);
      if (role === 'source') {
        m.fps = num(need(obj, 'fps'), 'fps', 0, MAX_FPS, true);
      } else if (role === 'viewer') {
        m.mesh = optional(obj, 'mesh', ident);
        m.codec = codec(need(obj, 'codec'));
        m.compact = obj.compact === undefined || obj.compact === null ? false : bool(obj.compact, 'compact');
      } else {
        throw bad(`${JSON.stringify(role)} is not a role (source, viewer)`, 'role');
      }
      break;
    }
    case 'fap': {
      m.n = int(need(obj, 'n'), 'n', 0, Number.MAX_SAFE_INTEGER);
      m.t = optional(obj, 't', num);
      const f = need(obj, 'f');
      if (f === null || typeof f !== 'object' || Array.isArray(f) || f instanceof Uint8Array) {
        throw bad('expected a map of FAP number → value', 'f');
      }
      m.f = fapMap(f);
      m.vis = optional(obj, 'vis', intList, 4, VIS_HIGH);
      m.exp = optional(obj, 'exp', intList, 6, EXP_HIGH);
      break;
    }
    case 'bye':
      m.reason = optional(obj, 'reason', text);
      break;
    case 'welcome':
      m.session = ident(need(obj, 'session'), 'session');
      m.max_fps = num(need(obj, 'max_fps'), 'max_fps', 0, MAX_FPS, true);
      break;
    case 'mesh_info': {
      m.mesh = ident(need(obj, 'mesh'), 'mesh');
      m.vertices = int(need(obj, 'vertices'), 'vertices', 1, 1 << 24);
      m.codec = codec(need(obj, 'codec'));
      m.step = num(need(obj, 'step'), 'step', 1e-30, 1e12); // messages.STEP_RANGE
      m.bbox_diagonal = num(need(obj, 'bbox_diagonal'), 'bbox_diagonal', 0, 1e12, true);
      m.compact = obj.compact === undefined || obj.compact === null ? false : bool(obj.compact, 'compact');
      const faces = obj.faces;
      if (faces !== undefined && faces !== null) {
        if (!Array.isArray(faces) || faces.length > 256) throw bad('expected a list of mesh ids', 'faces');
        m.faces = faces.map((x) => ident(x, 'faces'));
      } else {
        m.faces = null;
      }
      // the FAP semantics the face plays (protocol/semantics.py); null: not said (standard)
      m.semantics = optional(obj, 'semantics', ident);
      break;
    }
    case 'delta':
      m.n = int(need(obj, 'n'), 'n', 0, Number.MAX_SAFE_INTEGER);
      m.t_src = optional(obj, 't_src', num);
      m.t_srv = num(need(obj, 't_srv'), 't_srv');
      m.codec = codec(need(obj, 'codec'));
      m.d = bin(need(obj, 'd'), 'd');
      break;
    case 'operator':
      Object.assign(m, validateOperator(obj));
      break;
    case 'status':
      m.source = bool(need(obj, 'source'), 'source');
      m.fps_in = num(need(obj, 'fps_in'), 'fps_in', 0, 1e6);
      m.fps_out = optional(obj, 'fps_out', num, 0, 1e6);
      m.viewers = optional(obj, 'viewers', int, 0, 2 ** 31);
      m.message = optional(obj, 'message', text);
      break;
    case 'error':
      m.code = int(need(obj, 'code'), 'code', 1000, 4999);
      m.message = text(need(obj, 'message'), 'message');
      break;
    default:
      throw new WireError(`${JSON.stringify(type.slice(0, 40))} is not a protocol v1 message type`, CLOSE_CODES.unknown_type, 'type');
  }
  return m;
}

function shape(v, field) {
  if (!Array.isArray(v) || v.length < 1 || v.length > 3) throw bad('expected a list of 1..3 dimensions', field);
  return v.map((x) => int(x, field, 0, 1 << 24));
}

function validateOperator(obj) {
  const V = int(need(obj, 'vertices'), 'vertices', 1, 1 << 24);
  const K = int(need(obj, 'feature_points'), 'feature_points', 1, 255);
  const ell = shape(need(obj, 'ell_shape'), 'ell_shape');
  if (ell.length !== 2 || ell[0] !== V || ell[1] < 1 || ell[1] > 64) throw bad(`expected [${V}, 1..64]`, 'ell_shape');
  const W = ell[1];
  const ws = shape(need(obj, 'weights_shape'), 'weights_shape');
  const perAxis = ws.length === 3;
  if (ws[0] !== V || ws[1] !== W || (ws.length === 3 && ws[2] !== 3) || ws.length === 1) {
    throw bad(`expected [${V}, ${W}] or [${V}, ${W}, 3]`, 'weights_shape');
  }
  const indices = bin(need(obj, 'indices'), 'indices');
  if (indices.length !== V * W) throw bad(`${indices.length} bytes, expected ${V * W}`, 'indices');
  for (let i = 0; i < indices.length; i++) {
    if (indices[i] >= K) throw bad(`feature-point index ${indices[i]} >= K = ${K}`, 'indices');
  }
  const weights = floats(bin(need(obj, 'weights'), 'weights'), V * W * (perAxis ? 3 : 1), 'weights');
  const A = floats(bin(need(obj, 'A'), 'A'), 3 * K * NUM_FAPS, 'A');
  const shifts = (raw) => {
    if (!Array.isArray(raw) || raw.length > 3) throw bad('expected at most 3 [fap, axis, sign, unit]', 'rigid.shift');
    return raw.map((r) => {
      if (!Array.isArray(r) || r.length !== 4) throw bad('expected [fap, axis, sign, unit]', 'rigid.shift');
      const sign = int(r[2], 'rigid.shift', -1, 1);
      if (sign === 0) throw bad('sign must be -1 or +1', 'rigid.shift');
      const unit = num(r[3], 'rigid.shift', -1e6, 1e6);
      return [int(r[0], 'rigid.shift', 3, NUM_FAPS), int(r[1], 'rigid.shift', 0, 2), sign, Math.fround(unit)];
    });
  };
  const rawRigid = obj.rigid ?? [];
  if (!Array.isArray(rawRigid) || rawRigid.length > 64) throw bad('expected a list of rigid parts', 'rigid');
  const rigid = rawRigid.map((part) => {
    if (part === null || typeof part !== 'object' || Array.isArray(part)) throw bad('expected a map', 'rigid');
    const vb = bin(need(part, 'v'), 'rigid.v');
    if (vb.length % 4 !== 0) throw bad('vertex index bytes are not a multiple of 4', 'rigid.v');
    const vertices = typed(vb, Uint32Array, vb.length / 4);
    for (let i = 0; i < vertices.length; i++) {
      if (vertices[i] >= V) throw bad(`vertex index ${vertices[i]} >= V = ${V}`, 'rigid.v');
    }
    const pivot = need(part, 'pivot');
    if (!Array.isArray(pivot) || pivot.length !== 3) throw bad('expected [x, y, z]', 'rigid.pivot');
    const rot = need(part, 'rot');
    if (!Array.isArray(rot) || rot.length > 8) throw bad('expected at most 8 [fap, axis, sign]', 'rigid.rot');
    return {
      name: ident(need(part, 'name'), 'rigid.name'),
      vertices,
      pivot: Float32Array.from(pivot.map((p) => num(p, 'rigid.pivot'))),
      rot: rot.map((r) => {
        if (!Array.isArray(r) || r.length !== 3) throw bad('expected [fap, axis, sign]', 'rigid.rot');
        const sign = int(r[2], 'rigid.rot', -1, 1);
        if (sign === 0) throw bad('sign must be -1 or +1', 'rigid.rot');
        return [int(r[0], 'rigid.rot', 3, NUM_FAPS), int(r[1], 'rigid.rot', 0, 2), sign];
      }),
      shift: shifts(part.shift ?? []),
    };
  });
  const extras = {};
  if (obj.unidirectional !== undefined && obj.unidirectional !== null) {
    const u = bin(obj.unidirectional, 'unidirectional');
    if (u.length !== NUM_FAPS || u.some((x) => x > 1)) throw bad('expected 68 flags of 0/1', 'unidirectional');
    extras.unidirectional = u;
  }
  for (const [key, rows] of [['visemes', 15], ['expressions', 7]]) {
    if (obj[key] !== undefined && obj[key] !== null) {
      extras[key] = floats(bin(obj[key], key), rows * NUM_FAPS, key);
    }
  }
  return {
    vertices: V,
    feature_points: K,
    ell_shape: ell,
    weights_shape: ws,
    indices,
    weights,
    A,
    rigid,
    ...extras,
  };
}

// Little-endian typed views; the payload is copied only when its offset is misaligned.
function typed(bytes, Type, count) {
  if (!LITTLE_ENDIAN) throw new CodecError('facecast needs a little-endian platform');
  if (bytes.byteLength !== count * Type.BYTES_PER_ELEMENT) {
    throw new CodecError(`${bytes.byteLength} bytes, expected ${count * Type.BYTES_PER_ELEMENT}`);
  }
  if (bytes.byteOffset % Type.BYTES_PER_ELEMENT === 0) return new Type(bytes.buffer, bytes.byteOffset, count);
  return new Type(bytes.slice().buffer, 0, count);
}

function floats(bytes, count, field) {
  if (bytes.byteLength !== count * 4) throw bad(`${bytes.byteLength} bytes, expected ${count * 4}`, field);
  const out = typed(bytes, Float32Array, count);
  for (let i = 0; i < out.length; i++) {
    if (!Number.isFinite(out[i])) throw bad('contains NaN or infinity', field);
  }
  return out;
}

// --- messages ------------------------------------------------------------------------------
/**
 * Decode one binary WebSocket message into a validated wire object.
 * @param {Uint8Array|ArrayBuffer} bytes
 * @returns {object}
 */
export function decodeMessage(bytes) {
  const u8 = bytes instanceof Uint8Array ? bytes : new Uint8Array(bytes);
  let obj;
  try {
    obj = msgpackDecode(u8, { maxStrLength: u8.length, maxBinLength: u8.length, maxArrayLength: u8.length, maxMapLength: u8.length, maxExtLength: 0 });
  } catch (err) {
    throw new WireError(`not a msgpack document (${err.message})`, CLOSE_CODES.bad_msgpack);
  }
  return validateMessage(obj);
}

/**
 * Encode a wire object (validated first) into one binary WebSocket message.
 * `f` may be a Map<number, number> or an object with numeric-string keys; both go out as
 * msgpack integer keys. Optional fields that are null/undefined are left out.
 * @param {object} msg
 * @returns {Uint8Array}
 */
export function encodeMessage(msg) {
  const m = validateMessage(msg.type === 'operator' ? operatorBytes(msg) : msg);
  const out = {};
  for (const [key, value] of Object.entries(m)) {
    if (value === null || value === undefined) continue;
    out[key] = value;
  }
  if (m.type === 'operator') {
    out.weights = new Uint8Array(m.weights.buffer, m.weights.byteOffset, m.weights.byteLength);
    out.A = new Uint8Array(m.A.buffer, m.A.byteOffset, m.A.byteLength);
    out.rigid = m.rigid.map((p) => ({
      name: p.name,
      v: new Uint8Array(p.vertices.buffer, p.vertices.byteOffset, p.vertices.byteLength),
      pivot: Array.from(p.pivot),
      rot: p.rot,
      ...(p.shift?.length ? { shift: p.shift } : {}),
    }));
  }
  if (m.type === 'fap') {
    delete out.f;
    return appendFapMap(msgpackEncode(out, { ignoreUndefined: true }), m.f);
  }
  return msgpackEncode(out, { ignoreUndefined: true });
}

const asBytes = (v) => (ArrayBuffer.isView(v) ? new Uint8Array(v.buffer, v.byteOffset, v.byteLength) : v);

// A decoded operator holds typed arrays; the wire holds their little-endian bytes.
function operatorBytes(msg) {
  return {
    ...msg,
    indices: asBytes(msg.indices),
    weights: asBytes(msg.weights),
    A: asBytes(msg.A),
    unidirectional: asBytes(msg.unidirectional),
    visemes: asBytes(msg.visemes),
    expressions: asBytes(msg.expressions),
    rigid: (msg.rigid ?? []).map((p) => ({
      name: p.name,
      v: asBytes(p.v ?? p.vertices),
      pivot: Array.from(p.pivot),
      rot: p.rot,
      ...(p.shift?.length ? { shift: p.shift } : {}),
    })),
  };
}

// @msgpack/msgpack writes every map key as a string, but `f` has integer keys: write that map
// by hand (header, fixint key, msgpack value) and append it as the last entry of the outer map.
function appendFapMap(head, f) {
  if (head[0] < 0x80 || head[0] >= 0x8f) throw new Error('fap message header is not a small fixmap');
  const parts = [];
  let size = 0;
  const push = (bytes) => { parts.push(bytes); size += bytes.length; };
  push(Uint8Array.of(0xa1, 0x66)); // "f"
  push(f.size < 16 ? Uint8Array.of(0x80 + f.size) : Uint8Array.of(0xde, f.size >> 8, f.size & 0xff));
  for (const [n, value] of [...f.entries()].sort((a, b) => a[0] - b[0])) {
    push(Uint8Array.of(n)); // 3..68: positive fixint
    push(msgpackEncode(value));
  }
  const out = new Uint8Array(head.length + size);
  out.set(head);
  out[0] += 1;
  let pos = head.length;
  for (const part of parts) {
    out.set(part, pos);
    pos += part.length;
  }
  return out;
}

export { encodeMessage as encode, decodeMessage as decode };

// --- delta payloads --------------------------------------------------------------------------
/** Payload bytes per vertex for the uncompressed codecs. */
export const BYTES_PER_VERTEX = Object.freeze({ f32: 12, q16: 6 });

function checkArgs(codecName, payload, vertexCount, step) {
  if (!CODECS.includes(codecName)) throw new CodecError(`${codecName} is not a codec`);
  if (!(payload instanceof Uint8Array)) throw new CodecError('payload must be a Uint8Array');
  if (!Number.isInteger(vertexCount) || vertexCount < 1) throw new CodecError(`vertex count ${vertexCount} must be >= 1`);
  if (codecName !== 'f32' && !(Number.isFinite(step) && step > 0)) throw new CodecError(`step ${step} must be > 0`);
}

function outBuffer(out, vertexCount) {
  if (out === undefined || out === null) return new Float32Array(vertexCount * 3);
  if (!(out instanceof Float32Array) || out.length !== vertexCount * 3) {
    throw new CodecError(`out must be a Float32Array of ${vertexCount * 3}`);
  }
  return out;
}

function q16Into(raw, vertexCount, step, out) {
  const codes = typed(raw, Int16Array, vertexCount * 3);
  const V = vertexCount;
  for (let i = 0, j = 0; i < V; i++, j += 3) {
    out[j] = codes[i] * step;
    out[j + 1] = codes[V + i] * step;
    out[j + 2] = codes[2 * V + i] * step;
  }
  return out;
}

/**
 * Decode an f32 or q16 payload synchronously.
 * @param {'f32'|'q16'} codecName
 * @param {Uint8Array} payload
 * @param {number} vertexCount V
 * @param {number} step mesh_info.step (mesh units)
 * @param {Float32Array} [out] V*3 buffer to fill (allocated when absent)
 * @returns {Float32Array} V*3 interleaved x, y, z displacements, mesh units
 */
export function decodeDeltasSync(codecName, payload, vertexCount, step, out) {
  checkArgs(codecName, payload, vertexCount, step);
  const dst = outBuffer(out, vertexCount);
  if (codecName === 'f32') {
    if (payload.byteLength !== vertexCount * 12) {
      throw new CodecError(`f32 payload has ${payload.byteLength} bytes, expected ${vertexCount * 12}`);
    }
    const src = typed(payload, Float32Array, vertexCount * 3);
    for (let i = 0; i < src.length; i++) {
      if (!Number.isFinite(src[i])) throw new CodecError('f32 payload contains NaN or infinity');
    }
    dst.set(src);
    return dst;
  }
  if (codecName === 'q16') {
    if (payload.byteLength !== vertexCount * 6) {
      throw new CodecError(`q16 payload has ${payload.byteLength} bytes, expected ${vertexCount * 6}`);
    }
    return q16Into(payload, vertexCount, step, dst);
  }
  throw new CodecError('q16z needs the asynchronous decodeDeltas()');
}

/**
 * Inflate a zlib (RFC 1950) stream, refusing more than `expected` bytes of output.
 * @param {Uint8Array} payload
 * @param {number} expected exact inflated size
 * @returns {Promise<Uint8Array>}
 */
export async function inflate(payload, expected) {
  const ds = new DecompressionStream('deflate');
  const writer = ds.writable.getWriter();
  const reader = ds.readable.getReader();
  // write and close without awaiting: backpressure would deadlock before the reader runs
  writer.write(payload).catch(() => {});
  writer.close().catch(() => {});
  const raw = new Uint8Array(expected);
  let size = 0;
  try {
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      if (size + value.byteLength > expected) {
        reader.cancel().catch(() => {});
        throw new CodecError(`q16z payload inflates past ${expected} bytes`);
      }
      raw.set(value, size);
      size += value.byteLength;
    }
  } catch (err) {
    if (err instanceof CodecError) throw err;
    throw new CodecError(`q16z payload is not a zlib stream (${err.message})`);
  }
  if (size !== expected) throw new CodecError(`q16z payload inflates to ${size} bytes, expected ${expected}`);
  // Some DecompressionStream implementations ignore bytes after the zlib stream; the stream's
  // Adler-32 trailer must be the payload's last 4 bytes, which catches appended junk too.
  const n = payload.length;
  const trailer = ((payload[n - 4] << 24) | (payload[n - 3] << 16) | (payload[n - 2] << 8) | payload[n - 1]) >>> 0;
  if (n < 6 || trailer !== adler32(raw)) throw new CodecError('q16z payload has bytes after its zlib stream');
  return raw;
}

/** Adler-32 (RFC 1950) of `bytes`. */
export function adler32(bytes) {
  let a = 1;
  let b = 0;
  for (let i = 0; i < bytes.length; ) {
    const end = Math.min(i + 3800, bytes.length); // 3800 steps cannot overflow before the modulo
    for (; i < end; i++) {
      a += bytes[i];
      b += a;
    }
    a %= 65521;
    b %= 65521;
  }
  return ((b << 16) | a) >>> 0;
}

/**
 * Decode any delta payload.
 * @param {'f32'|'q16'|'q16z'} codecName
 * @param {Uint8Array} payload the `d` of a delta message
 * @param {number} vertexCount V (mesh_info.vertices)
 * @param {number} step mesh_info.step
 * @param {Float32Array} [out] V*3 buffer to fill
 * @returns {Promise<Float32Array>} V*3 interleaved displacements, mesh units
 */
export async function decodeDeltas(codecName, payload, vertexCount, step, out) {
  checkArgs(codecName, payload, vertexCount, step);
  if (codecName !== 'q16z') return decodeDeltasSync(codecName, payload, vertexCount, step, out);
  const raw = await inflateQ16z(payload, vertexCount);
  return q16Into(raw, vertexCount, step, outBuffer(out, vertexCount));
}

/**
 * The q16 bytes inside a q16z payload: inflate, then interleave the low-byte plane and the
 * high-byte plane back into little-endian int16 codes.
 * @param {Uint8Array} payload
 * @param {number} vertexCount V
 * @returns {Promise<Uint8Array>} 6*V bytes of q16 payload
 */
export async function inflateQ16z(payload, vertexCount) {
  const planes = await inflate(payload, vertexCount * 6);
  const n = vertexCount * 3;
  const q16 = new Uint8Array(n * 2);
  for (let i = 0; i < n; i++) {
    q16[2 * i] = planes[i];
    q16[2 * i + 1] = planes[n + i];
  }
  return q16;
}
