"""Options records: the frozen dataclasses that hold a job's options (``StitchOptions``,
``RetargetOptions``, ``PlanOptions``), overridden by field name and written out as plain
values. (No numpy: the command line reads the records' defaults without the core.)"""

from dataclasses import asdict, fields, replace

from .errors import MocapfitError


class OptionsRecord:
    """The shared behaviour of the options dataclasses; ``KIND`` names their fields in a
    refusal ("stitch option")."""

    KIND = "option"

    @classmethod
    def of(cls, options=None, **overrides):
        """``options`` (a record of this class, or None for the defaults) with
        ``overrides`` (field names); an unknown name is refused in one line."""
        base = cls() if options is None else options
        unknown = sorted(set(overrides) - {f.name for f in fields(cls)})
        if unknown:
            raise MocapfitError(f"unknown {cls.KIND}{'s' if len(unknown) > 1 else ''}: {', '.join(unknown)}")
        return replace(base, **overrides) if overrides else base

    def to_dict(self):
        """The options as plain values (a report's ``options``)."""
        return asdict(self)
