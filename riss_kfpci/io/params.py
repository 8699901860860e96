"""
Engine parameters from a yaml file: a flat mapping or the ROS 2 parameter-file form.

Accepted forms::

    gyro_noise_radps: 0.001          # flat: EngineConfig keys (and node keys)

    riss_kfpci_node:                 # ROS 2: also '/riss_kfpci_node', '/ns/riss_kfpci_node',
      ros__parameters:               # and the wildcard '/**' (applied first, then the node's)
        gyro_noise_radps: 0.001

Nested mappings inside ``ros__parameters`` become dotted names, as in ROS. Entries for other
nodes are ignored. Numbers are read as the node reads them (rcl's yaml parser): besides YAML
1.1's floats, an exponent without a dot (``1e-3``) and ``nan`` / ``inf`` are floats too. A key
that is neither an EngineConfig field nor a known node parameter is left out with a warning
naming the closest known key (``unknown_key_warning``), in the tools as in the node, so a
misspelt parameter never passes silently.

The node's topic names and message types are parameters too: ``input_topics`` gives the tools
(replay, evaluate, play, record) the same names and types as the node from the same file.
"""

from dataclasses import dataclass, fields
import difflib
import logging
from pathlib import Path
import re
from typing import Any, Iterable, Mapping, TYPE_CHECKING

import yaml

from riss_kfpci.core.config import ConfigError, EngineConfig
from riss_kfpci.core.constants import NODE_NAME
from riss_kfpci.io.msgtypes import GPS_VEL_MSG_TYPES, SPEED_MSG_TYPES

if TYPE_CHECKING:
    from riss_kfpci.io.bags import TopicNames

_LOG = logging.getLogger(__name__)
WILDCARD = '/**'
# The node parameter naming each input role's topic, and its message type where it has one.
TOPIC_PARAMETERS = {'imu': 'imu_topic', 'speed': 'speed_topic', 'gps_fix': 'gps_fix_topic',
                    'gps_vel': 'gps_vel_topic', 'temperature': 'temperature_topic'}
MSG_TYPE_PARAMETERS = {'speed': ('speed_msg_type', SPEED_MSG_TYPES),
                       'gps_vel': ('gps_vel_msg_type', GPS_VEL_MSG_TYPES)}


class ParameterLoader(yaml.SafeLoader):
    """YAML 1.1 as PyYAML reads it, plus the floats that rcl's parser (strtod) also takes."""


ParameterLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^(?:[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)[eE][-+]?[0-9]+'
               r'|(?i:[-+]?(?:inf|infinity|nan)))$'),
    list('-+0123456789.iInN'))


def _node_defaults() -> dict[str, Any]:
    """The node's own parameters and defaults: the package's params.yaml but the engine's."""
    defaults = Path(__file__).resolve().parents[1] / 'params.yaml'
    node_section = yaml.safe_load(defaults.read_text())[NODE_NAME]['ros__parameters']
    engine_keys = {f.name for f in fields(EngineConfig)}
    return {k: v for k, v in node_section.items() if k not in engine_keys}


NODE_DEFAULTS = _node_defaults()
# Parameters of the node (or of ROS itself) that are not EngineConfig fields.
NODE_PARAMETER_NAMES = frozenset(NODE_DEFAULTS) | {'use_sim_time'}


def closest_key(key: str, known: Iterable[str]) -> str | None:
    """The known key most like ``key`` (a misspelling), or None when none is close."""
    matches = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return matches[0] if matches else None


def unknown_key_warning(key: str, known: Iterable[str], source: str) -> str:
    """'source: unknown parameter key (ignored); did you mean closest?'."""
    closest = closest_key(key, known)
    hint = f'; did you mean {closest}?' if closest else ''
    return f'{source}: unknown parameter {key} (ignored){hint}'


@dataclass(frozen=True)
class Parameters:
    """A parameter file split into the engine configuration and the node-only values."""

    engine: EngineConfig
    node: Mapping[str, Any]


def _flatten(values: Mapping, prefix: str = '') -> dict[str, Any]:
    out = {}
    for key, value in values.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            out.update(_flatten(value, f'{name}.'))
        else:
            out[name] = value
    return out


def _is_node_entry(key: str, node_name: str) -> bool:
    return key == WILDCARD or key.lstrip('/') == node_name or key.endswith(f'/{node_name}')


def _ros_parameters(document: Mapping, node_name: str, source: str) -> dict[str, Any]:
    merged = {}
    entries = [(key, value) for key, value in document.items()
               if isinstance(value, Mapping) and 'ros__parameters' in value]
    if len(entries) != len(document):
        raise ConfigError(f'{source}: mixes ROS node entries (with ros__parameters) and plain '
                          f'keys')
    matching = sorted((e for e in entries if _is_node_entry(str(e[0]), node_name)),
                      key=lambda e: e[0] != WILDCARD)
    if not matching:
        raise ConfigError(f'{source}: no parameters for node {node_name!r} (or {WILDCARD!r}); '
                          f'found {", ".join(str(k) for k, _ in entries)}')
    for _, entry in matching:
        params = entry['ros__parameters'] or {}
        if not isinstance(params, Mapping):
            raise ConfigError(f'{source}: ros__parameters must be a mapping')
        merged.update(_flatten(params))
    return merged


def read_parameter_mapping(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """Read the flat parameter mapping of a yaml file in either form; ConfigError if bad."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding='utf-8')
    except OSError as error:
        raise ConfigError(f'cannot read parameter file {source}: {error.strerror}') from None
    try:
        document = yaml.load(text, Loader=ParameterLoader)  # a SafeLoader
    except yaml.YAMLError as error:
        raise ConfigError(f'{source}: not valid yaml ({error})') from None
    if document is None:
        return {}
    if not isinstance(document, Mapping):
        raise ConfigError(f'{source}: expected a mapping at the top level')
    if any(isinstance(v, Mapping) and 'ros__parameters' in v for v in document.values()):
        return _ros_parameters(document, node_name, source)
    return _flatten(document)


def load_parameters(path: str | Path, node_parameters: Iterable[str] = NODE_PARAMETER_NAMES,
                    node_name: str = NODE_NAME) -> Parameters:
    """
    Split a parameter file into an EngineConfig and the node parameters.

    Unknown keys are left out with a warning naming the closest known key; a bad value raises
    ConfigError.
    """
    values = read_parameter_mapping(path, node_name)
    engine_keys = {f.name for f in fields(EngineConfig)}
    node_keys = set(node_parameters)
    for key in sorted(set(values) - engine_keys - node_keys):
        _LOG.warning(unknown_key_warning(key, engine_keys | node_keys, str(path)))
        del values[key]
    try:
        engine = EngineConfig.from_mapping({k: v for k, v in values.items() if k in engine_keys})
    except ConfigError as error:
        raise ConfigError(f'{path}: {error}') from None
    return Parameters(engine=engine,
                      node={k: v for k, v in values.items() if k not in engine_keys})


def input_topics(node: Mapping[str, Any]) -> 'TopicNames':
    """
    The node's input topics named by the node parameters (the defaults where not given).

    A bag holds absolute names: a relative parameter ('imu/data') names '/imu/data' there, as
    it does for a node in the root namespace.
    """
    from riss_kfpci.io.bags import TopicNames  # rosbags: not for the node's --help
    names = {role: _absolute(str(node.get(key, NODE_DEFAULTS[key])))
             for role, key in TOPIC_PARAMETERS.items()}
    return TopicNames(**names)


def input_msgtypes(node: Mapping[str, Any]) -> dict[str, str]:
    """Role -> message type of the inputs whose type the node parameters name (ConfigError)."""
    msgtypes = {}
    for role, (key, choices) in MSG_TYPE_PARAMETERS.items():
        if key not in node:
            continue
        name = str(node[key])
        if name not in choices:
            raise ConfigError(f'{key}: {name!r} is not one of {", ".join(choices)}')
        msgtypes[role] = choices[name]
    return msgtypes


def node_topics(node: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    """(inputs, outputs): the node's topic names in the root namespace, as a bag holds them."""
    inputs = [_absolute(str(node.get(key, NODE_DEFAULTS[key])))
              for key in TOPIC_PARAMETERS.values()]
    outputs = [_absolute(str(node.get(key, NODE_DEFAULTS[key])))
               for key in ('odometry_topic', 'fix_topic')] + ['/diagnostics']
    return inputs, outputs


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else f'/{topic.lstrip("~/")}'
