"""Instrument test records in: files -> clean SI arrays, with every reading rule in one place.

  read_record(paths, format="auto", columns=None, units=None, compression="auto", tare="pre",
              contact="auto", ...) -> Record        (rheobatch.records.read)
  Record: t [s], d [m], F [N] from contact on (compression positive), the raw columns, notes
  as_arrays(record) -> dict of plain arrays and the phase list (what fit / protocol consume)
  parse_pairs("time=Elapsed Time,force=Load N") -> a column mapping or units dict
  synthetic: write_bose, write_mts, write_csv of a known history (tests, examples)

Modules: units (tables, where a unit is written), parse (text -> table), formats (which column
is which), conditioning (sampling, phases, signs, contact, tare), record (Record), read.
docs/records.md describes the formats and rules.
"""
_EXPORTS = {"read_record": "read", "Record": "record", "Uniform": "record", "as_arrays": "record",
            "parse_pairs": "formats", "FORMAT_NAMES": "formats"}
__all__ = sorted(_EXPORTS)


def __getattr__(name):
    import importlib
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rheobatch.records' has no attribute {name!r}")
