// Delta payloads decoded into one preallocated Float32Array per stream.
//
// The byte layouts and the checks are protocol.js' (decodeDeltasSync / inflate); this class
// only owns the output buffer so that the per-frame path allocates nothing for f32 and q16.
// q16z must be inflated first (asynchronous: the browser's DecompressionStream).

import { decodeDeltasSync, inflateQ16z } from './wire.js';

export class DeltaDecoder {
  /**
   * @param {number} vertexCount V (mesh_info.vertices)
   * @param {number} step quantisation step of q16/q16z, mesh units (mesh_info.step)
   */
  constructor(vertexCount, step) {
    this.vertexCount = vertexCount;
    this.step = step;
    this.out = new Float32Array(vertexCount * 3);
  }

  /**
   * Decode an f32 or q16 payload (for q16z: the inflated bytes, with codec "q16").
   * @returns {Float32Array} (V*3) this decoder's buffer, overwritten by the next call
   */
  decode(codec, bytes) {
    return decodeDeltasSync(codec, bytes, this.vertexCount, this.step, this.out);
  }

  /** The q16 bytes inside a q16z payload. */
  inflate(bytes) {
    return inflateQ16z(bytes, this.vertexCount);
  }
}
