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
The cases of a campaign and the key of a run: pure functions of the description.

A case is the fixed values plus one draw of every sampled parameter (:func:`sample_cases`,
quantiles from SHA-256, the same on every machine); a run's key is the hash of exactly
what it depends on (:func:`run_key`).
"""

from dataclasses import asdict
import hashlib

from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.campaign.spec import CampaignError, parameter_spec
from kite_mpc.evaluation.store import dumps


def quantile(campaign_seed, case, name):
    """
    Return the quantile in [0, 1) of parameter ``name`` in case ``case``.

    From SHA-256 of (campaign seed, case, name): the same on every machine and numpy
    version, and independent of the number of cases and of the other parameters, so a
    campaign grown from 50 to 100 cases keeps its first 50.
    """
    digest = hashlib.sha256(f'{int(campaign_seed)}/{int(case)}/{name}'.encode()).digest()
    return int.from_bytes(digest[:8], 'big') / 2.0 ** 64


def sample_cases(campaign):
    """Return [(case index, overlay {name: value})]: the fixed values plus the samples."""
    out = []
    for i in range(campaign.cases):
        overlay = dict(campaign.fixed)
        for r in campaign.parameters:
            overlay[r.name] = r.value(quantile(campaign.seed, i, r.name),
                                      parameter_spec(r.name).kind)
        out.append((i, overlay))
    return out


def base_values(campaign):
    """Return the shipped YAML's values with the campaign's base file over them."""
    from kite_mpc.nodes import parameters as params
    return params.load_layered(sc.default_config_file(), campaign.config or '')


def case_values(base, overlay):
    """Return the resolved values of a case; raise CampaignError naming a bad value."""
    from kite_mpc.nodes.parameter_checks import check_values
    values = dict(base)
    values.update(overlay)
    try:
        check_values({k: v for k, v in values.items() if _known(k)})
    except ValueError as err:
        raise CampaignError(str(err)) from None
    return values


def _known(name):
    from kite_mpc.nodes.parameter_table import SPEC_BY_NAME
    return name in SPEC_BY_NAME


def digest(value):
    """Return the SHA-256 hex digest of the canonical JSON of ``value``."""
    return hashlib.sha256(dumps(value).encode()).hexdigest()


def run_key(values, scenario, controller, seed, mode, settle, start=None):
    """
    Return the stable key of a run: 16 hex digits of the hash of what it depends on.

    ``values`` are the resolved parameter values (L0 included as guidance.lookahead),
    ``scenario`` a Scenario, ``start`` (s0, d0, eta2_0) a domain-of-attraction cell's start
    (None: the scenario's); canonical JSON (sorted keys, exact floats), so the key is
    independent of the order of anything and of the machine that computes it.
    """
    what = dict(values=values, scenario=asdict(scenario), controller=str(controller),
                seed=int(seed), mode=str(mode), settle=float(settle))
    if start is not None:
        what['start'] = [float(x) for x in start]
    return digest(what)[:16]
