"""What both ends of facecast agree on: MPEG-4 tables, the ``.fap`` format, wire messages and
vertex-delta codecs. Pure: no sockets, no files; depends on numpy and msgpack only."""

from .errors import CloseCode, CodecError, FapFileError, ProtocolError, TableError, WireError
from .faps import FAPS, NUM_FAPS, Fap, Fapu, fap, fap_index
from .feature_points import FEATURE_POINTS, FeaturePoint, fp
from .frame import Expression, FapFrame, Viseme

__all__ = [
    "FAPS",
    "FEATURE_POINTS",
    "NUM_FAPS",
    "CloseCode",
    "CodecError",
    "Expression",
    "Fap",
    "FapFileError",
    "FapFrame",
    "Fapu",
    "FeaturePoint",
    "ProtocolError",
    "TableError",
    "Viseme",
    "WireError",
    "fap",
    "fap_index",
    "fp",
]
