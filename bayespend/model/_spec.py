"""Objects from their JSON descriptions (``{"type": ..., **parameters}``)."""


def build(spec: dict, builders: dict, what: str):
    """Call ``builders[spec["type"]](**rest)``, with errors that name ``what``."""
    spec = dict(spec)
    kind = spec.pop("type", None)
    if kind not in builders:
        raise ValueError(f"unknown {what} type {kind!r}; expected one of {', '.join(builders)}")
    try:
        return builders[kind](**spec)
    except TypeError as exc:
        raise ValueError(f"bad parameters for {what} {kind!r}: {exc}") from None
