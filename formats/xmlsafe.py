"""One hardened XML parser for every untrusted file (configs, GML, Lanelet2 OSM).

No entity resolution, no DTD loading, no network, no huge-tree tricks: an entity-expansion bomb
or an external entity is an error naming the file, never a hang or a read of another file.
"""

from __future__ import annotations

from pathlib import Path

from lxml import etree

from lbl.errors import FormatError


def safe_parser(*, schema: etree.XMLSchema | None = None) -> etree.XMLParser:
    """An lxml parser that resolves nothing and reads nothing but the given bytes."""
    return etree.XMLParser(
        resolve_entities=False,
        no_network=True,
        load_dtd=False,
        dtd_validation=False,
        huge_tree=False,
        remove_comments=False,
        schema=schema,
    )


def parse_xml(path: Path | str, *, what: str = "XML file") -> etree._ElementTree:
    """Parse an untrusted XML file safely.

    Args:
        path: the file.
        what: what the file is meant to be, for the error message.

    Raises:
        FormatError: unreadable, not well-formed, or declaring entities (rejected outright so that
            neither a bomb nor an external entity can do anything).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read {what}: {exc.strerror}", where=str(p)) from None
    try:
        tree = etree.ElementTree(etree.fromstring(data, safe_parser()))
    except etree.XMLSyntaxError as exc:
        line = exc.lineno or 0
        raise FormatError(f"not a well-formed {what}: {exc.msg}", where=f"{p}:{line}") from None
    doc = tree.docinfo
    dtd = doc.internalDTD
    if dtd is not None and list(dtd.iterentities()):  # type: ignore[attr-defined]
        raise FormatError(f"{what} declares XML entities; refused for safety", where=str(p))
    for el in tree.iter():
        if isinstance(el, etree._Entity):
            raise FormatError(
                f"{what} uses XML entities; refused for safety", where=f"{p}:{el.sourceline}"
            )
    return tree
