# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
A campaign's description (:class:`Campaign`) and its checks, from a YAML mapping.

Names (scenarios, controllers, parameters against kite_mpc/nodes/parameter_table.py),
ranges (min <= max, inside the parameter's own range), fixed values and the grid are
checked before anything runs: bad input is a :class:`CampaignError` naming the cause.
"""

from dataclasses import asdict, dataclass, field
import math
from pathlib import Path

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import scenarios as sc

#: the keys a campaign YAML may hold
YAML_KEYS = ('name', 'config', 'scenarios', 'controllers', 'l0_sweep', 'seeds', 'duration',
             'settle', 'mode', 'cases', 'seed', 'parameters', 'set', 'doa')


class CampaignError(ValueError):
    """A campaign that cannot run as described (bad input): the message names the cause."""


@dataclass(frozen=True)
class Range:
    """One sampled parameter: uniform (or log-uniform) in [low, high]."""

    name: str           # [-] dotted ROS parameter name (kite_mpc.nodes.parameter_table)
    low: float          # [unit of the parameter] smallest value
    high: float         # [unit of the parameter] largest value
    scale: str = 'uniform'   # [-] 'uniform' or 'log' (log-uniform: needs low > 0)

    def value(self, u, kind):
        """Return the value at the quantile ``u`` in [0, 1) as the parameter's type."""
        if self.scale == 'log':
            x = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            x = self.low + u * (self.high - self.low)
        x = min(self.high, max(self.low, x))
        return int(round(x)) if kind is int else float(x)


@dataclass(frozen=True)
class Campaign:
    """What a campaign runs (the YAML's keys; see docs/campaigns.md)."""

    name: str = 'campaign'          # [-] shown in the report
    config: str = ''                # [-] base parameter file over the shipped YAML ('' none)
    scenarios: tuple = ()           # [-] scenario names (kite_mpc.evaluation.scenarios)
    controllers: tuple = ('guidance', 'mpc_strict')   # [-] controller names
    l0_sweep: tuple = ()            # [m] K_GL's look-aheads (empty: the config's L0 only)
    seeds: tuple = (1,)             # [-] plant seeds of every run
    duration: float = None          # [s] simulated time of every run (None: the scenario's)
    settle: float = mt.SETTLE       # [s] settling time before the steady-state window
    mode: str = 'deterministic'     # [-] budget mode (controllers.BUDGET_MODES)
    cases: int = 1                  # [-] sampled cases (1 without parameters: the base)
    seed: int = 1                   # [-] campaign seed of the sampling
    parameters: tuple = ()          # [-] Range per sampled parameter
    fixed: dict = field(default_factory=dict)   # [-] values set in every case ('set:')
    doa: tuple = ()                 # [-] (cells in d, cells in eta, duration [s]) of the
    #                                 domain-of-attraction grid per case ('doa:'; () none)

    def describe(self):
        """Return the description as plain JSON data (what campaign.json holds)."""
        d = asdict(self)
        d['parameters'] = [asdict(r) for r in self.parameters]
        return d


def parameter_spec(name):
    """Return the range-table entry of parameter ``name``; CampaignError if there is none."""
    from kite_mpc.nodes.parameter_table import SPEC_BY_NAME   # data only, no rclpy
    if name not in SPEC_BY_NAME:
        import difflib
        close = difflib.get_close_matches(name, list(SPEC_BY_NAME), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ''
        raise CampaignError(f"unknown parameter '{name}'{hint}: not in "
                            f"kite_mpc/nodes/parameter_table.py")
    return SPEC_BY_NAME[name]


def _range(name, text):
    """Return the Range of a YAML entry: [lo, hi], [lo, hi, log] or {min, max, scale}."""
    spec = parameter_spec(name)
    if spec.kind not in (float, int):
        raise CampaignError(f"parameter '{name}' is a {spec.kind.__name__}: only numbers "
                            f"can be sampled (set it under 'set:')")
    scale = 'uniform'
    if isinstance(text, dict):
        unknown = set(text) - {'min', 'max', 'scale'}
        if unknown or not {'min', 'max'} <= set(text):
            raise CampaignError(f"range of '{name}': expected {{min, max[, scale]}}, got "
                                f"{text!r}")
        low, high, scale = text['min'], text['max'], text.get('scale', 'uniform')
    elif isinstance(text, (list, tuple)) and len(text) in (2, 3):
        low, high = text[0], text[1]
        scale = text[2] if len(text) == 3 else 'uniform'
    else:
        raise CampaignError(f"range of '{name}': expected [min, max] or [min, max, log], "
                            f"got {text!r}")
    try:
        low, high = float(low), float(high)
    except (TypeError, ValueError):
        raise CampaignError(f"range of '{name}': min and max must be numbers, got "
                            f"{text!r}") from None
    if scale not in ('uniform', 'log'):
        raise CampaignError(f"range of '{name}': scale must be 'uniform' or 'log', got "
                            f"{scale!r}")
    if not (math.isfinite(low) and math.isfinite(high)):
        raise CampaignError(f"range of '{name}': min and max must be finite")
    if low > high:
        raise CampaignError(f"range of '{name}': min {low:g} > max {high:g} "
                            f"[{spec.unit}]")
    if scale == 'log' and not low > 0.0:
        raise CampaignError(f"range of '{name}': a log scale needs min > 0, got {low:g}")
    for bound, v in (('min', low), ('max', high)):
        if (spec.low is not None and v < spec.low) or (spec.high is not None and v > spec.high):
            raise CampaignError(f"range of '{name}': {bound} {v:g} [{spec.unit}] is outside "
                                f"the parameter's range [{spec.low:g}, {spec.high:g}]")
    return Range(name, low, high, scale)


def _names(value, what):
    if isinstance(value, str):
        value = value.split()
    if not isinstance(value, (list, tuple)) or not value:
        raise CampaignError(f'{what}: expected a non-empty list, got {value!r}')
    return tuple(str(v) for v in value)


def _seeds(value):
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise CampaignError(f'seeds: expected N >= 1 (seeds 1..N) or a list, got {value}')
        return tuple(range(1, value + 1))
    if isinstance(value, (list, tuple)) and value and all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value):
        return tuple(sorted(set(int(s) for s in value)))
    raise CampaignError(f'seeds: expected N >= 1 or a list of integers >= 0, got {value!r}')


def make_campaign(doc, base_dir='.'):
    """
    Return the :class:`Campaign` of a YAML mapping ``doc``; raise CampaignError if bad.

    Checks names (scenarios, controllers, parameters against parameter_table.SPECS),
    ranges (min <= max, inside the parameter's own range) and the fixed values.
    ``config`` is resolved against ``base_dir``, then the current folder, then the
    installed share/kite_mpc/config.
    """
    if not isinstance(doc, dict):
        raise CampaignError(f'a campaign is a mapping of {", ".join(YAML_KEYS)}')
    unknown = sorted(set(doc) - set(YAML_KEYS))
    if unknown:
        raise CampaignError(f'unknown campaign key(s) {unknown}; known: {", ".join(YAML_KEYS)}')
    kw = {}
    if 'name' in doc:
        kw['name'] = str(doc['name'])
    if doc.get('config'):
        kw['config'] = resolve_config(str(doc['config']), base_dir)
    if 'scenarios' not in doc:
        raise CampaignError('scenarios: name at least one scenario')
    kw['scenarios'] = _names(doc['scenarios'], 'scenarios')
    try:
        sc.scenarios_by_name(kw['scenarios'])
    except ValueError as err:
        raise CampaignError(str(err)) from None
    if 'controllers' in doc:
        kw['controllers'] = _names(doc['controllers'], 'controllers')
    for n in kw.get('controllers', Campaign.controllers):
        if n not in ctl.NAMES:
            raise CampaignError(f'unknown controller {n!r}; choose from {", ".join(ctl.NAMES)}')
    if doc.get('l0_sweep'):
        try:
            sweep = tuple(sorted({float(x) for x in doc['l0_sweep']}))
        except (TypeError, ValueError):
            raise CampaignError(f"l0_sweep: expected numbers [m], got {doc['l0_sweep']!r}") \
                from None
        if not all(x > 0.0 for x in sweep):
            raise CampaignError('l0_sweep: every L0 must be > 0 [m]')
        _check_value('guidance.lookahead', sweep[0])
        _check_value('guidance.lookahead', sweep[-1])
        kw['l0_sweep'] = sweep
    if 'seeds' in doc:
        kw['seeds'] = _seeds(doc['seeds'])
    for key in ('duration', 'settle'):
        if doc.get(key) is not None:
            try:
                kw[key] = float(doc[key])
            except (TypeError, ValueError):
                raise CampaignError(f'{key}: expected seconds, got {doc[key]!r}') from None
    if 'duration' in kw and not kw['duration'] > 0.0:
        raise CampaignError('duration must be > 0 [s]')
    if 'settle' in kw and not kw['settle'] >= 0.0:
        raise CampaignError('settle must be >= 0 [s]')
    if 'mode' in doc:
        if doc['mode'] not in ctl.BUDGET_MODES:
            raise CampaignError(f"mode: {doc['mode']!r} is not one of "
                                f"{', '.join(ctl.BUDGET_MODES)}")
        kw['mode'] = str(doc['mode'])
    for key in ('cases', 'seed'):
        if key in doc:
            v = doc[key]
            if not isinstance(v, int) or isinstance(v, bool) or v < (1 if key == 'cases' else 0):
                raise CampaignError(f'{key}: expected an integer >= '
                                    f'{1 if key == "cases" else 0}, got {v!r}')
            kw[key] = int(v)
    params = doc.get('parameters') or {}
    if not isinstance(params, dict):
        raise CampaignError("parameters: expected a mapping 'name: [min, max]'")
    kw['parameters'] = tuple(_range(str(k), v) for k, v in sorted(params.items()))
    fixed = doc.get('set') or {}
    if not isinstance(fixed, dict):
        raise CampaignError("set: expected a mapping 'name: value'")
    for k, v in fixed.items():
        _check_value(str(k), v)
    both = sorted(set(fixed) & set(params))
    if both:
        raise CampaignError(f'{both[0]!r} is both sampled (parameters) and set (set)')
    kw['fixed'] = {str(k): fixed[k] for k in sorted(fixed)}
    if doc.get('doa'):
        kw['doa'] = _doa(doc['doa'])
    if not kw['parameters']:
        kw['cases'] = 1
    return Campaign(**kw)


def _doa(value):
    """Return (n_d, n_eta, duration) of 'doa: true' or 'doa: {size: [N_D, N_ETA], duration}'."""
    if value is True:
        value = {}
    if not isinstance(value, dict) or set(value) - {'size', 'duration'}:
        raise CampaignError(f'doa: expected true or {{size: [N_D, N_ETA], duration: S}}, '
                            f'got {value!r}')
    try:
        grid = sc.doa_grid(False, value.get('size'), value.get('duration'))
    except (TypeError, ValueError) as err:
        raise CampaignError(f'doa: {err}') from None
    if not grid.duration > 0.0:
        raise CampaignError('doa: duration must be > 0 [s]')
    return (len(grid.d_values), len(grid.eta_values), grid.duration)


def _check_value(name, value):
    from kite_mpc.nodes.parameter_checks import check_value   # ROS-free
    try:
        check_value(parameter_spec(name), value)
    except ValueError as err:
        raise CampaignError(str(err)) from None


def resolve_config(name, base_dir='.'):
    """Return the path of a parameter file named in a campaign (see make_campaign)."""
    candidates = [Path(base_dir) / name, Path(name)]
    shipped = sc.default_config_file()
    if shipped:
        candidates.append(Path(shipped).parent / name)
    for c in candidates:
        if c.is_file():
            return str(c.resolve())
    raise CampaignError(f"config: parameter file '{name}' not found (looked in "
                        f"{', '.join(str(c.parent) for c in candidates)})")


def read_yaml(filename):
    """Return the YAML document of a campaign file ({} if empty); CampaignError if unreadable."""
    import yaml
    try:
        with open(filename) as handle:
            return yaml.safe_load(handle) or {}
    except OSError as err:
        raise CampaignError(f'cannot read campaign {filename}: {err.strerror}') from None
    except yaml.YAMLError as err:
        raise CampaignError(f'campaign {filename} is not YAML: {err}') from None


def load_campaign(filename):
    """Return the :class:`Campaign` of a YAML file."""
    return make_campaign(read_yaml(filename), Path(filename).resolve().parent)
