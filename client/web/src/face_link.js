// What a viewer page holds for the stream it watches: the loaded face, the delta decoder or the
// compact deformer built for it, and the order in which the stream's messages may touch them.
//
// mesh_info may have to fetch a face over HTTP before anything else can run, and the operator
// (compact mode) arrives on the socket while that fetch is still pending. So every message that
// builds state (a face switch, mesh_info, operator) runs on one serial queue, each after the
// previous has finished; frames (delta, fap) are applied at once, and only when the state they
// need is in place; a frame that comes earlier is dropped (the next one supersedes it).
//
// No DOM here: the page injects how a face is loaded and shown, so node tests can drive it.

import { CompactDeformer } from './compact.js';
import { DeltaDecoder } from './delta_codec.js';

/** q16z frames being inflated at once; beyond this a frame is skipped (each decodes on its own). */
export const MAX_PENDING_DECODES = 3;

/** Errors the page keeps for its state snapshot; older ones are only in the console. */
export const ERROR_LOG_LIMIT = 100;

/** The most recent `limit` messages, and how many were pushed in all. */
export class ErrorLog {
  constructor(limit = ERROR_LOG_LIMIT) {
    if (!(Number.isInteger(limit) && limit > 0)) throw new RangeError(`error log limit ${limit}: expected an integer > 0`);
    this.limit = limit;
    this.items = [];
    this.total = 0;
  }

  push(text) {
    this.items.push(text);
    this.total += 1;
    if (this.items.length > this.limit) this.items.splice(0, this.items.length - this.limit);
  }

  list() {
    return this.items.slice();
  }
}

/**
 * Whether `geometry` (as api.geometry returns it) is the face `face` was built from.
 * @param {{neutral: Float32Array, indices: Uint32Array}} face
 * @param {{positions: Float32Array, indices: Uint32Array}} geometry
 */
export function sameGeometry(face, geometry) {
  return equalArrays(face.neutral, geometry.positions) && equalArrays(face.indices, geometry.indices);
}

function equalArrays(a, b) {
  if (!a || !b || a.length !== b.length) return false;
  for (let i = 0; i < a.length; i += 1) {
    if (a[i] !== b[i]) return false;
  }
  return true;
}

export class FaceLink {
  /**
   * @param {object} deps
   * @param {(id: string, current: object|null) => Promise<object>} deps.load  fetch face `id` and
   *   show it; resolves to the shown face ({vertexCount, neutral (V*3 float32, mesh units),
   *   applyDeltas(Float32Array V*3)}). With `current` (the loaded face of that id) it may
   *   resolve to `current` itself when the server's geometry has not changed.
   * @param {(text: string) => void} deps.report  a problem the user should see
   * @param {(msg: object) => void} [deps.onInfo]  mesh_info was applied: frames may follow
   * @param {(ms: number, frame: number) => void} [deps.onUpdate]  a frame reached the face
   * @param {(vertices: number, step: number) => object} [deps.makeDecoder]
   * @param {(op: object, neutral: Float32Array) => object} [deps.makeDeformer]
   * @param {() => number} [deps.now]  milliseconds, for the update cost
   */
  constructor({
    load,
    report,
    onInfo = () => {},
    onUpdate = () => {},
    makeDecoder = (vertices, step) => new DeltaDecoder(vertices, step),
    makeDeformer = (op, neutral) => new CompactDeformer(op, neutral),
    now = () => performance.now(),
  }) {
    Object.assign(this, { load, report, onInfo, onUpdate, makeDecoder, makeDeformer, now });
    this.face = null;
    this.meshId = null;
    this.info = null; // the mesh_info in force; null until it has been applied
    this.decoder = null;
    this.deformer = null;
    this.scratch = null;
    this.mode = 'deltas';
    this.ready = false;
    this.generation = 0; // one per watched stream: queued work of an abandoned one is skipped
    this.infosSeen = 0; // mesh_info messages of this stream: one per connection
    this.queue = Promise.resolve();
    this.pendingDecodes = 0;
    this.skipped = 0;
    this.decodeChain = Promise.resolve();
  }

  /**
   * Run `task(live)` after every earlier one; its failure is reported, never left unhandled.
   * A task of a stream abandoned before it starts is skipped; `live()` tells a running one
   * whether its stream is still the watched one.
   */
  enqueue(what, task) {
    const generation = this.generation;
    const live = () => generation === this.generation;
    const run = async () => {
      if (!live()) return;
      try {
        await task(live);
      } catch (err) {
        this.report(`${what}: ${err.message}`);
      }
    };
    this.queue = this.queue.then(run);
    return this.queue;
  }

  /**
   * A new stream (session, face, codec or mode changed): nothing built for the previous one may
   * touch what comes next, including q16z frames still inflating. Then load face `id` if given.
   */
  watch(id) {
    this.generation += 1;
    this.infosSeen = 0;
    this.decoder = null;
    this.deformer = null;
    this.info = null;
    this.ready = false;
    if (!id) return this.queue;
    return this.enqueue(`face ${id}`, async () => {
      if (id !== this.meshId || !this.face) this.install(id, await this.load(id, null));
    });
  }

  install(id, face) {
    if (face !== this.face) this.deformer = null;
    this.face = face;
    this.meshId = id;
  }

  /** The face on screen is stale (its FDP was replaced): the next watch() loads it again. */
  forget() {
    this.face = null;
    this.meshId = null;
  }

  /** The connection was lost: nothing is live until the next mesh_info. */
  lost() {
    this.ready = false;
  }

  /**
   * mesh_info: make sure the face it names is the one loaded (id, vertex count; after a
   * reconnect the server may have restarted with new geometry under the same id), then build
   * the decoder.
   */
  meshInfo(msg) {
    const reconnect = this.infosSeen > 0;
    this.infosSeen += 1;
    this.decoder = null; // frames for the previous face must not reach the new one
    this.info = null;
    this.ready = false;
    return this.enqueue(`face ${msg.mesh}`, async (live) => {
      const stale = !this.face || msg.mesh !== this.meshId || msg.vertices !== this.face.vertexCount;
      if (stale) {
        this.install(msg.mesh, await this.load(msg.mesh, null));
      } else if (reconnect) {
        try {
          this.install(msg.mesh, await this.load(msg.mesh, this.face));
        } catch (err) {
          // the face on screen still matches mesh_info: show the stream on it rather than nothing
          this.report(`face ${msg.mesh}: could not re-check its geometry after reconnecting (${err.message})`);
        }
      }
      // abandoned while loading: the face is on screen (keep it), the rest is the next stream's
      if (!live()) return;
      if (msg.vertices !== this.face.vertexCount) {
        throw new Error(`mesh_info says ${msg.vertices} vertices, the loaded face has ${this.face.vertexCount}`);
      }
      this.info = msg;
      this.decoder = this.makeDecoder(msg.vertices, msg.step);
      this.deformer = null; // each connection sends its own operator
      this.mode = msg.compact ? 'compact' : 'deltas';
      this.ready = true;
      this.onInfo(msg);
    });
  }

  /** operator (compact mode): build the deformer on the face mesh_info settled. */
  operator(msg) {
    return this.enqueue('compact operator', async () => {
      if (!this.info) return; // its mesh_info failed, and said why
      if (msg.vertices !== this.face.vertexCount) {
        throw new Error(`operator for ${msg.vertices} vertices, the loaded face has ${this.face.vertexCount}`);
      }
      this.deformer = this.makeDeformer(msg, this.face.neutral);
      if (!this.scratch || this.scratch.length !== this.face.vertexCount * 3) {
        this.scratch = new Float32Array(this.face.vertexCount * 3);
      }
      this.mode = 'compact';
    });
  }

  /**
   * A delta frame. Returns whether it was taken (false before its mesh_info is in place).
   * q16z payloads inflate asynchronously, one after another.
   */
  delta(msg) {
    const decoder = this.decoder;
    if (!decoder) return false;
    if (msg.codec !== 'q16z') {
      try {
        this.applyPayload(decoder, msg.codec, msg.d, msg.n);
      } catch (err) {
        this.report(`frame ${msg.n}: ${err.message}`);
      }
      return true;
    }
    if (this.pendingDecodes >= MAX_PENDING_DECODES) {
      this.skipped += 1;
      return true;
    }
    this.pendingDecodes += 1;
    this.decodeChain = this.decodeChain
      .then(() => decoder.inflate(msg.d))
      .then((raw) => {
        // a face switch or a new mesh_info while inflating: this frame belongs to the old face
        if (decoder === this.decoder) this.applyPayload(decoder, 'q16', raw, msg.n);
      })
      .catch((err) => this.report(`frame ${msg.n}: ${err.message}`))
      .finally(() => { this.pendingDecodes -= 1; });
    return true;
  }

  applyPayload(decoder, codec, bytes, number) {
    const t0 = this.now();
    this.face.applyDeltas(decoder.decode(codec, bytes));
    this.onUpdate(this.now() - t0, number);
  }

  /** A compact fap frame. Returns whether it was applied (false before the operator). */
  fap(msg) {
    if (!this.deformer) return false;
    const t0 = this.now();
    this.deformer.deformInto(msg.f, this.scratch, msg.vis ?? null, msg.exp ?? null);
    this.face.applyDeltas(this.scratch);
    this.onUpdate(this.now() - t0, msg.n);
    return true;
  }
}
