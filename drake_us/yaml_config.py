"""Reading a configuration dataclass from a YAML file with ``yaml_load_typed``, refused in one line.

A module whose dataclasses are loaded here must not use ``from __future__ import annotations``:
``yaml_load_typed`` needs the real field types, not their names as strings.
"""

from pathlib import Path

from drake_us.errors import DrakeUsError


def LoadConfigFile(schema, path: "str | Path | None", *, what: str):
    """Reads ``schema`` (a dataclass type) from the YAML file ``path``; None -> the defaults.

    Keys left out keep their defaults; an unknown key, a wrong type or a missing file raises
    DrakeUsError naming ``what`` (e.g. "scan config").
    """
    if path is None:
        return schema()
    from pydrake.common.yaml import yaml_load_typed

    path = Path(path)
    if not path.is_file():
        raise DrakeUsError(f"the {what} {path} does not exist")
    try:
        return yaml_load_typed(schema=schema, filename=str(path), defaults=schema())
    except Exception as e:  # yaml_load_typed raises RuntimeError/TypeError with a long message
        raise DrakeUsError(f"the {what} {path} is not valid: {_FirstLine(e)}") from None


def ConfigWithFields(config, fields: dict, *, what: str):
    """A copy of the dataclass ``config`` with ``fields`` (name -> plain YAML value: numbers,
    lists, mappings for nested dataclasses) read over it against its own schema; an unknown
    name or a wrong type raises DrakeUsError naming ``what``."""
    import yaml
    from pydrake.common.yaml import yaml_load_typed

    try:
        return yaml_load_typed(schema=type(config), data=yaml.safe_dump(dict(fields)),
                               defaults=config)
    except Exception as e:
        raise DrakeUsError(f"{what} {', '.join(sorted(fields))}: {_FirstLine(e)}") from None


def _FirstLine(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
