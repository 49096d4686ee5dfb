"""What a stage holds, without reading a motion from it: its Skeleton prims (which one
``read_usd`` takes, and why the others are unreadable) and what USD's own validators
say. ``formats.usd.read`` selects from the same table, so the listing and the read
agree on which skeleton is read."""

from pathlib import Path

from mocapfit.errors import InputError, MocapfitError

from .pxr import fetch_text, joint_time_samples, load_pxr, one_line, open_stage, show, typed, usd_messages, usd_quiet


def skeleton_table(stage, pxr, path="<usd>"):
    """(cache, [(prim, query, entry dict, why unreadable or None, the bound animation's
    joint transform time samples, its translations', rotations' and scales' own)]) for
    every Skeleton prim of the stage (``joint_time_samples``; no animation: [], None)."""
    Usd, UsdSkel = pxr.Usd, pxr.UsdSkel
    predicate = Usd.TraverseInstanceProxies()
    cache = UsdSkel.Cache()
    prims = list(stage.Traverse(predicate))
    for p in prims:
        if p.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(p), predicate)
    table = []
    for p in prims:
        if not p.IsA(UsdSkel.Skeleton):
            continue
        skel = UsdSkel.Skeleton(p)
        query = cache.GetSkelQuery(skel)
        field = f"{p.GetPath()}.joints"
        joints = list(typed(fetch_text(skel.GetJointsAttr().Get, path, field), pxr.Vt.TokenArray, path, field) or [])
        anim_q = query.GetAnimQuery() if query else None
        anim_ok = bool(anim_q)
        own, samples = joint_time_samples(anim_q.GetPrim(), pxr) if anim_ok else (None, [])
        root = UsdSkel.Root.Find(p)
        entry = {
            "path": str(p.GetPath()),
            "joints": len(joints),
            "skel_root": str(root.GetPath()) if root else None,
            "animation": str(anim_q.GetPrim().GetPath()) if anim_ok else None,
            "animation_joints": len(anim_q.GetJointOrder()) if anim_ok else 0,
            "time_samples": len(samples),
            "start": float(samples[0]) if samples else None,
            "end": float(samples[-1]) if samples else None,
            "readable": bool(joints) and anim_ok and bool(query),
            "selected": False,
        }
        why = None
        if not joints:
            why = "no joints"
        elif not query:
            # UsdSkel gives no query for a skeleton whose joint paths it cannot order
            ok, text = UsdSkel.Topology(joints).Validate()
            why = f"invalid joint hierarchy: {show(one_line(text), 200)}" if not ok else "UsdSkel cannot read it"
        elif not anim_ok:
            why = "no animation bound (skel:animationSource)"
        table.append((p, query, entry, why, samples, own))
    return cache, table


def select_skeleton(table, skeleton, path):
    if skeleton is not None:
        want = str(skeleton)
        for row in table:
            if row[2]["path"] == want:
                if row[3] is not None:
                    raise InputError(f"skeleton {want}: {row[3]}", path, field="--skeleton")
                return row
        known = ", ".join(r[2]["path"] for r in table) or "none"
        raise InputError(f"no Skeleton prim at {show(want)} (skeletons: {known})", path, field="--skeleton")
    for row in table:
        if row[3] is None:
            return row
    if not table:
        raise InputError("no UsdSkel Skeleton in the stage, so no motion to read", path)
    why = "; ".join(f"{e['path']}: {reason}" for _, _, e, reason, _, _ in table)
    raise InputError(f"no animated skeleton in the stage ({why})", path)


def list_skeletons(path, skeleton=None):
    """The Skeleton prims of a USD stage, as dicts: ``path``, ``joints``, ``skel_root``,
    ``animation`` (bound SkelAnimation path or None), ``animation_joints``,
    ``time_samples``, ``start``/``end`` (time codes), ``readable`` (has joints and an
    animation) and ``selected`` (the one ``read_usd(path, skeleton)`` would read)."""
    pxr = load_pxr()
    path = Path(path)
    with usd_quiet(pxr):
        try:
            stage = open_stage(path, pxr)
            _, table = skeleton_table(stage, pxr, path)
        except pxr.Tf.ErrorException as e:
            raise InputError(f"USD cannot read the stage: {usd_messages(e)}", path) from None
    entries = [e for _, _, e, _, _, _ in table]
    try:
        select_skeleton(table, skeleton, path)[2]["selected"] = True
    except MocapfitError:
        pass
    return entries


def validate_usd(path):
    """Run every registered ``pxr.UsdValidation`` validator on the stage at ``path``.

    Returns a list of ``{"type", "validator", "name", "message"}`` dicts, one per
    finding (type "Error", "Warn" or "Info"); an empty list means the stage is clean.
    """
    pxr = load_pxr()
    from pxr import UsdValidation

    stage = open_stage(path, pxr)
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    out = []
    for e in context.Validate(stage):
        if e.HasNoError():
            continue
        v = e.GetValidator()
        out.append({
            "type": e.GetType().displayName if hasattr(e.GetType(), "displayName") else str(e.GetType()),
            "validator": v.GetMetadata().name if v else "",
            "name": str(e.GetName()),
            "message": e.GetMessage(),
        })
    return out
