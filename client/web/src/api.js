// The server's HTTP API (server/web/routes.py): sessions, meshes, geometry, texture, weights, FDP.

import { decode } from '@msgpack/msgpack';

async function get(path, what) {
  // With a viewer token configured, the server lets only viewers (and the admin) read faces.
  const token = api.token();
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  const response = await fetch(path, { cache: 'no-store', headers });
  if (!response.ok) {
    let detail = '';
    try {
      const body = await response.json();
      detail = body.detail ?? body.message ?? '';
    } catch { /* not JSON */ }
    throw new Error(`${what}: HTTP ${response.status} from ${path}${detail ? ` (${detail})` : ''}`);
  }
  return response;
}

/** A request with the admin token (uploads, FDP edits); the error says what the server said. */
async function send(method, path, body, what) {
  const token = api.adminToken();
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  if (typeof body === 'string') headers['Content-Type'] = 'application/json';
  const response = await fetch(path, { method, body, headers, cache: 'no-store' });
  if (!response.ok) {
    let detail = '';
    try {
      const json = await response.json();
      detail = json.detail ?? json.message ?? '';
    } catch { /* not JSON */ }
    const hint = response.status === 401 ? ' (give the admin token)' : '';
    throw new Error(`${what}: HTTP ${response.status}${detail ? `: ${detail}` : ''}${hint}`);
  }
  return response;
}

async function getJson(path, what) {
  return (await get(path, what)).json();
}

/** A typed array over msgpack bin bytes, copied when misaligned. */
function typed(bytes, Type, what) {
  if (!(bytes instanceof Uint8Array)) throw new Error(`geometry field ${what} is not binary`);
  if (bytes.byteLength % Type.BYTES_PER_ELEMENT !== 0) {
    throw new Error(`geometry field ${what} has ${bytes.byteLength} bytes, not a multiple of ${Type.BYTES_PER_ELEMENT}`);
  }
  const aligned = bytes.byteOffset % Type.BYTES_PER_ELEMENT === 0 ? bytes : bytes.slice();
  return new Type(aligned.buffer, aligned.byteOffset, aligned.byteLength / Type.BYTES_PER_ELEMENT);
}

export const api = {
  /** The credential sent with every read (the page sets it: its token fields). */
  token: () => null,
  /** The admin token, sent with uploads and FDP edits (the page's admin token field). */
  adminToken: () => null,
  sessions: () => getJson('/api/sessions', 'session list'),
  meshes: () => getJson('/api/meshes', 'face list'),
  mesh: (id) => getJson(`/api/meshes/${encodeURIComponent(id)}`, `face ${id}`),
  check: (id) => getJson(`/api/meshes/${encodeURIComponent(id)}/check`, `FDP check of ${id}`),

  /** Neutral geometry: {positions (V*3 f32), indices (F*3 u32), normals|null, uvs|null, fpVertices}. */
  async geometry(id) {
    const response = await get(`/api/meshes/${encodeURIComponent(id)}/geometry`, `geometry of ${id}`);
    return parseGeometry(decode(new Uint8Array(await response.arrayBuffer())));
  },

  /** The face's base-colour image as a Blob (PROTOCOL.md §3.4.1). */
  async texture(id) {
    const response = await get(`/api/meshes/${encodeURIComponent(id)}/texture`, `texture of ${id}`);
    return response.blob();
  },

  /** Upload a head (a FormData of mesh, material files, fdp, id): {id, state, status}. */
  async upload(form) {
    return (await send('POST', '/api/meshes', form, 'upload')).json();
  },

  /** The face's FDP as facecast-fdp/1 JSON (what saveFdp takes back). */
  fdp: (id) => getJson(`/api/meshes/${encodeURIComponent(id)}/fdp`, `FDP of ${id}`),

  /** Replace the face's FDP (the face is rebuilt): {id, revision, status}. */
  async saveFdp(id, doc) {
    const path = `/api/meshes/${encodeURIComponent(id)}/fdp`;
    return (await send('PUT', path, JSON.stringify(doc), `saving the FDP of ${id}`)).json();
  },

  /** The heat-map of one point under a draft FDP: (V,) float32. */
  async previewWeights(id, fp, doc) {
    const path = `/api/meshes/${encodeURIComponent(id)}/fdp/weights/${encodeURIComponent(fp)}`;
    const response = await send('POST', path, JSON.stringify(doc), `heat-map of ${fp} on the draft`);
    return typed(new Uint8Array(await response.arrayBuffer()), Float32Array, 'weights');
  },

  /** Weights of one feature point: (V,) float32. */
  async weights(id, fp) {
    const response = await get(
      `/api/meshes/${encodeURIComponent(id)}/weights/${encodeURIComponent(fp)}`,
      `weights of ${fp} on ${id}`,
    );
    return typed(new Uint8Array(await response.arrayBuffer()), Float32Array, 'weights');
  },
};

/** Validate and type the geometry map the server sends (PROTOCOL.md §3.4.1). */
export function parseGeometry(map) {
  const positions = typed(map.positions, Float32Array, 'positions');
  const indices = typed(map.indices, Uint32Array, 'indices');
  const V = positions.length / 3;
  if (!Number.isInteger(V) || V < 1) throw new Error('geometry has no vertices');
  if (map.vertex_count !== undefined && map.vertex_count !== V) {
    throw new Error(`geometry says ${map.vertex_count} vertices but carries ${V}`);
  }
  for (let i = 0; i < indices.length; i += 1) {
    if (indices[i] >= V) throw new Error(`triangle index ${indices[i]} >= ${V} vertices`);
  }
  const normals = map.normals ? typed(map.normals, Float32Array, 'normals') : null;
  const uvs = map.uvs ? typed(map.uvs, Float32Array, 'uvs') : null;
  const cornerUvs = map.corner_uvs ? typed(map.corner_uvs, Float32Array, 'corner_uvs') : null;
  if (cornerUvs && cornerUvs.length !== indices.length * 2) {
    throw new Error(`geometry has ${cornerUvs.length / 2} corner UVs for ${indices.length} triangle corners`);
  }
  return {
    positions,
    indices,
    normals: normals && normals.length === positions.length ? normals : null,
    uvs: uvs && uvs.length === V * 2 ? uvs : null,
    cornerUvs,
    texture: map.texture ?? null,
    featurePoints: map.feature_points ?? {},
  };
}
