// What a dropped head becomes: the upload's form (the mesh, its material files, an FDP if one
// was dropped with it) and the words for its progress. No DOM here: node tests drive it.

export const MESH_SUFFIXES = ['.obj', '.ply', '.glb', '.gltf', '.stl', '.off'];
export const FDP_SUFFIXES = ['.json', '.fdp', '.txt', '.xml'];
export const MATERIAL_SUFFIXES = ['.mtl', '.png', '.jpg', '.jpeg', '.bmp', '.tga', '.tif', '.tiff', '.webp'];

function suffix(name) {
  const dot = name.lastIndexOf('.');
  return dot < 0 ? '' : name.slice(dot).toLowerCase();
}

/**
 * Sort dropped files into the upload's parts (server/web/uploads.py): exactly one mesh, at most
 * one FDP, any material files. Throws an Error saying what to drop instead.
 * @param {{name: string}[]} files
 * @returns {{mesh: object, fdp: object|null, materials: object[]}}
 */
export function sortFiles(files) {
  const meshes = files.filter((f) => MESH_SUFFIXES.includes(suffix(f.name)));
  const fdps = files.filter((f) => FDP_SUFFIXES.includes(suffix(f.name)));
  const materials = files.filter((f) => MATERIAL_SUFFIXES.includes(suffix(f.name)));
  const other = files.filter((f) => !meshes.includes(f) && !fdps.includes(f) && !materials.includes(f));
  if (meshes.length !== 1) {
    throw new Error(
      `drop one head: ${meshes.length ? `${meshes.length} meshes` : 'no mesh'} among ${files.map((f) => f.name).join(', ') || 'no files'}` +
        ` (a mesh is ${MESH_SUFFIXES.join(' ')}; with an OBJ drop its .mtl and images too)`,
    );
  }
  if (fdps.length > 1) throw new Error(`drop at most one FDP, not ${fdps.map((f) => f.name).join(', ')}`);
  if (other.length) throw new Error(`cannot upload ${other.map((f) => f.name).join(', ')}: not a mesh, FDP or material file`);
  return { mesh: meshes[0], fdp: fdps[0] ?? null, materials };
}

/** A face id from a file name, not among `taken`: the stem in [A-Za-z0-9_.-], -2, -3… after it. */
export function faceIdFor(name, taken) {
  const stem = name.replace(/^.*[\\/]/, '').replace(/\.[^.]*$/, '');
  const base = stem.replace(/[^A-Za-z0-9_.-]+/g, '_').replace(/^[._-]+/, '').slice(0, 56) || 'face';
  let id = base;
  for (let n = 2; taken.has(id); n += 1) id = `${base}-${n}`;
  return id;
}

const STAGES = {
  queued: 'waiting for a free loader',
  orient: 'finding the face',
  views: 'reading feature points',
  place: 'placing feature points',
  parse: 'reading the mesh',
  weights: 'computing weights',
};

/** One line for a face's loading (the `weights` block of /api/meshes/{id}, or `fdp_update`). */
export function progressText(state, { stage = '', done = 0, total = 0 } = {}, error = null) {
  if (state === 'failed') return `failed: ${error ?? 'unknown error'}`;
  if (state === 'ready') return 'ready';
  const what = STAGES[stage] ?? (stage || 'starting');
  return total > 0 ? `${what} ${Math.round((100 * done) / total)} %` : what;
}
