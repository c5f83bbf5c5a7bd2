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
Campaigns: many evaluation runs described once, run on Dask, resumable and reproducible.

Modules, each importing only those after it: :mod:`.cli` (``evaluate campaign``),
:mod:`.run` (the Dask driver), :mod:`.cluster`, :mod:`.task` (one run in a worker),
:mod:`.plan`, :mod:`.sampling`, :mod:`.spec`; the rows go to :mod:`kite_mpc.evaluation.store`,
which the report reads alone (docs/campaigns.md).
"""

from kite_mpc.evaluation.campaign.cli import campaign_parser, main, main_campaign  # noqa: F401
from kite_mpc.evaluation.campaign.plan import Plan  # noqa: F401
from kite_mpc.evaluation.campaign.run import Interrupted, run_campaign  # noqa: F401
from kite_mpc.evaluation.campaign.sampling import quantile, run_key, sample_cases  # noqa: F401
from kite_mpc.evaluation.campaign.spec import (Campaign, CampaignError,  # noqa: F401
                                               load_campaign, make_campaign, Range)
from kite_mpc.evaluation.campaign.task import run_task  # noqa: F401
