// Why the camera cannot be used, in plain words and with what to do.
//
// Browsers offer getUserMedia only in a secure context: an https:// page, or one from
// localhost. A friend's browser opening http://<lan-ip>:8765 has no navigator.mediaDevices at
// all, so the page has to say so before it tries; the server's side of the fix is
// `facecast serve --tls-self-signed` (or --tls-cert/--tls-key).

/**
 * The reason the camera is blocked before asking for it, or null when it may be asked for.
 * @param {{isSecureContext: boolean, mediaDevices: unknown, location: {protocol: string,
 *          host: string, pathname: string, search: string}}} env (the window's)
 * @returns {string | null}
 */
export function cameraBlocked(env) {
  const { location } = env;
  if (!env.isSecureContext) {
    const here = `${location.protocol}//${location.host}`;
    const secure = `https://${location.host}${location.pathname}${location.search}`;
    return (
      `Camera blocked: browsers allow it only on https:// pages or on localhost, and this page is ${here}. ` +
      `Open ${secure} instead; if that does not load, start the server with ` +
      '`facecast serve --tls-self-signed` (and accept the browser\'s warning once).'
    );
  }
  if (!env.mediaDevices) {
    return 'Camera unavailable: this browser offers no camera access (navigator.mediaDevices); use a current Chrome, Edge, Firefox or Safari.';
  }
  return null;
}

/**
 * A failed getUserMedia (or anything else `start` hit) in plain words.
 * @param {{name?: string, message?: string}} err
 * @returns {string}
 */
export function cameraFailure(err) {
  switch (err?.name) {
    case 'NotAllowedError':
    case 'SecurityError':
      return 'Camera permission denied: allow the camera for this site (the camera icon in the address bar, or the browser\'s site settings), then press Start camera again.';
    case 'NotFoundError':
    case 'OverconstrainedError':
      return 'No camera found: connect or enable a camera, then press Start camera again.';
    case 'NotReadableError':
    case 'AbortError':
      return 'The camera could not be opened: another program or tab may be using it; close that, then press Start camera again.';
    default:
      return `capture failed: ${err?.message ?? err}`;
  }
}
