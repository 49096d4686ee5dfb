"""The boundary with ``pxr``: importing it lazily (so that BVH-only work and ``--help``
never load it), opening a stage, an attribute's time samples and samples (from the
root layer where it holds the one opinion: a third of the time USD's resolution takes),
and keeping what USD prints off the terminal while turning it, and values from the file,
into one-line message text. Reading, listing and validating stages all go through here,
so USD's output is handled in one place."""

import contextlib
import io
import os
import re
from pathlib import Path

from mocapfit.errors import InputError, MissingExtraError


def load_pxr():
    """The pxr modules, or MissingExtraError naming the extra that brings them."""
    try:  # (each submodule, so that ``pxr.Gf`` and the rest are bound on the package)
        import pxr.Gf
        import pxr.Sdf
        import pxr.Tf
        import pxr.Usd
        import pxr.UsdGeom
        import pxr.UsdSkel
        import pxr.Vt
    except ImportError:
        raise MissingExtraError("USD support", "usd", "usd-core") from None
    return pxr


class Diagnostics:
    """Keeps USD's own warnings and errors off the terminal while a stage is read.

    USD's C++ code prints them to stderr, several lines for one problem, and goes on
    (an animation array of the wrong length quietly becomes the rest pose); the reader
    checks for those problems itself and says what is wrong in one line. ``take()``
    returns, and forgets, the messages collected so far.
    """

    def __init__(self, pxr):
        self._trap = self._ctx = self._delegate = None
        if hasattr(pxr.Tf, "DiagnosticTrap"):  # newer usd-core
            self._trap = pxr.Tf.DiagnosticTrap()
        else:
            from pxr import UsdUtils

            self._delegate = UsdUtils.CoalescingDiagnosticDelegate()

    def __enter__(self):
        if self._trap is not None:
            self._ctx = self._trap.__enter__()
        return self

    def take(self):
        if self._ctx is not None:
            found = list(self._ctx.GetErrors()) + list(self._ctx.GetWarnings())
            self._ctx.Clear()
        elif self._delegate is not None:
            found = self._delegate.TakeUncoalescedDiagnostics()
        else:
            found = []
        return [_commentary(d) for d in found]

    def __exit__(self, *exc):
        self.take()
        if self._trap is not None:
            self._trap.__exit__(None, None, None)
        self._delegate = None
        return False


def _commentary(diagnostic):
    try:
        return diagnostic.commentary
    except UnicodeDecodeError:  # USD quoting the file's own bytes
        return "(a message quoting text that is not UTF-8)"


def one_line(text):
    return " ".join(str(text).split())


def show(value, limit=60):
    """A value from the file as message text: on one line, escaped, not too long."""
    text = str(value)
    text = text if text.isprintable() else repr(text)[1:-1]
    return text if len(text) <= limit else text[:limit] + "..."


def usd_messages(exc):
    """The messages of a ``Tf.ErrorException``, on one line."""
    try:
        text = one_line(exc)
    except UnicodeDecodeError:  # USD quoting the file's own bytes
        return "its message quotes text that is not UTF-8"
    # "Error in 'Func' at line N in file F : 'message'" -> the messages only
    msgs = re.findall(r" in file \S+ : '(.*?)'(?= Error in |$)", text) or [text[:300]]
    return show("; ".join(msgs), 300)


def fetch_text(fetch, path, field):
    """``fetch()``, a pxr call returning data that holds text. Where the file's text is
    not UTF-8, Boost.Python prints the UnicodeDecodeError to ``sys.stderr`` and gives
    None (a whole customData dictionary goes missing); that becomes an InputError."""
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        value = fetch()
    if buf.getvalue():
        raise InputError(f"text that is not UTF-8 ({show(one_line(buf.getvalue()), 120)})", path, field=field)
    return value


def typed(value, vt_type, path, field, t=None):
    """``value`` (from a pxr ``Get``) if it is None or a ``vt_type`` array, else
    InputError: a damaged file can hold another type where the schema fixes one (UsdSkel
    ignores such a value, with a warning)."""
    if value is None or isinstance(value, vt_type):
        return value
    at = "" if t is None else f" at time code {show_tc(t)}"
    raise InputError(f"holds a {type(value).__name__}{at}, not a {vt_type.__name__}", path, field=field)


def show_tc(t):
    """A time code for a message."""
    return "default" if t is None or (hasattr(t, "IsDefault") and t.IsDefault()) else f"{float(t):g}"


@contextlib.contextmanager
def usd_quiet(pxr):
    """Keep what USD prints while a stage is read off the terminal: Tf's diagnostics
    (trapped: ``diagnostics.take()``), C code's writes to file descriptor 2 (discarded:
    a damaged .usdc makes the crate reader fprintf "failed call to posix_madvise(...)")
    and Boost.Python's reports of values it cannot convert (printed to ``sys.stderr``,
    the value then missing: collected in ``printed``). Yields (diagnostics, printed).
    Python warnings issued inside would be lost: hold them (``catch_warnings``)."""
    printed = io.StringIO()
    with Diagnostics(pxr) as diagnostics, _c_stderr_discarded(), contextlib.redirect_stderr(printed):
        yield diagnostics, printed


@contextlib.contextmanager
def _c_stderr_discarded():
    """Discard what is written to file descriptor 2 inside the block."""
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to protect
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
    finally:
        os.close(saved)


def open_stage(path, pxr):
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a file", path)
    if path.stat().st_size == 0:
        raise InputError("the file is empty, not a USD stage", path)
    try:
        stage = pxr.Usd.Stage.Open(str(path))
    except pxr.Tf.ErrorException as e:
        raise InputError(f"USD cannot open the stage: {usd_messages(e)}", path) from None
    if stage is None:
        raise InputError("USD cannot open the stage", path)
    return stage


def sample_rows(attr, pxr):
    """A function of a list of time codes giving ``attr``'s values there (a list), for
    the attribute's own authored time samples (``[None]``: its default). Where the root
    layer's spec is the attribute's one opinion and holds time samples (what
    ``write_usd`` writes), the samples are read from that layer
    (``Sdf.Layer.QueryTimeSample``, a value block given as None, as USD gives it), 2.5x
    faster a sample than ``Usd.AttributeQuery.Get``, and a time between the authored
    samples (a stage whose frame rate was edited) by the query, which interpolates;
    otherwise (sublayers, references, time offsets, value clips, a session opinion) all
    by the query, which resolves through all of them."""
    def queried(times):  # (the query made only when asked: what write_usd writes never needs it)
        query = pxr.Usd.AttributeQuery(attr)
        return [query.Get()] if times == [None] else [query.Get(t) for t in times]

    root = _root_opinion(attr, pxr)
    if root is None:
        return queried
    path, block, sample = attr.GetPath(), pxr.Sdf.ValueBlock, root.QueryTimeSample

    def rows(times):
        # (the tests by sets of types: a generator per sample cost a tenth of a read)
        if set(map(type, times)) != {float}:  # [None], or Usd.TimeCodes
            return queried(times)
        out = [sample(path, t) for t in times]
        kinds = set(map(type, out))
        if type(None) in kinds:  # no sample authored there: the query interpolates
            between = iter(queried([t for v, t in zip(out, times) if v is None]))
            out = [next(between) if v is None else v for v in out]
            kinds = set(map(type, out))
        if block in kinds:
            out = [None if type(v) is block else v for v in out]
        return out

    return rows


def _root_opinion(attr, pxr):
    """The stage's root layer where its spec of ``attr`` is the attribute's one opinion
    and holds time samples (what ``write_usd`` writes): there the layer's own samples
    are the attribute's. Else None (sublayers, references, time offsets, value clips, a
    session opinion: only USD's resolution tells)."""
    info = attr.GetResolveInfo()
    stack = attr.GetPropertyStack()
    root = attr.GetStage().GetRootLayer()
    if (info.GetSource() == pxr.Usd.ResolveInfoSourceTimeSamples and len(stack) == 1
            and stack[0].layer == root and stack[0].path == attr.GetPath()):
        return root
    return None


def time_samples(attr, pxr):
    """``attr.GetTimeSamples()``, a list of floats in ascending order; listed by the root
    layer where it holds the attribute's one opinion (``_root_opinion``), in a third of
    the time USD takes to resolve them."""
    root = _root_opinion(attr, pxr)
    return list(attr.GetTimeSamples()) if root is None else root.ListTimeSamplesForPath(attr.GetPath())


def joint_time_samples(anim_prim, pxr):
    """The time samples of a SkelAnimation's translations, rotations and scales: each
    one's (``time_samples``) and their union, ascending, which is UsdSkel's
    ``GetJointTransformTimeSamples`` (a third of its time on the files we write: 0.6
    against 1.9 ms on cmu_01_01's)."""
    anim = pxr.UsdSkel.Animation(anim_prim)
    own = tuple(time_samples(a, pxr) for a in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(),
                                                 anim.GetScalesAttr()))
    union = own[0] if own[0] == own[1] == own[2] else sorted(set().union(*own))
    return own, union
