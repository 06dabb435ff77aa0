"""ASCII ``.fap`` files (docs/FAP.md): the format, its quirks, a reader and a writer.

:mod:`protocol.fapfile.model` (the format's constants, header and file),
:mod:`protocol.fapfile.quirks` (the deviations real tools write, and how they are reported),
:mod:`protocol.fapfile.reader` (the lazy, quirk-tolerant reader, built on
:mod:`protocol.fapfile.lines`, :mod:`protocol.fapfile.header` and
:mod:`protocol.fapfile.values`) and :mod:`protocol.fapfile.writer` (the standard form that every
player reads).
"""
