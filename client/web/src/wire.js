// The page's view of the wire: re-exported from protocol.js, so
// everything in the page that speaks protocol v1 goes through one import.
export {
  SUBPROTOCOL,
  PROTOCOL_VERSION,
  encodeMessage,
  decodeMessage,
  decodeDeltasSync,
  inflate,
  inflateQ16z,
  MAX_FAP_VALUE,
} from './protocol.js';
