"""What a ``plan_status`` says: the values and the summary of a plan's or an input's status."""

from __future__ import annotations

import time

from nco2_ros.mission.ledger import Account
from nco2_ros.ros.job import Job
from nco2_ros.ros.outputs import ErrorCode, site_list
from nco2_ros.ros.params import LEDGER_RISK_POLICIES, Settings
from nco2_ros.ros.planning import Plan


def bound_name(settings: Settings) -> str:
    """Name the bound a plan is checked against under the settings' risk policy."""
    return 'mission allowance' if settings.risk_policy in LEDGER_RISK_POLICIES else 'P_f'


def bound_text(settings: Settings, bound: float) -> str:
    """Describe a plan's bound, e.g. ``allowance 0.123 (mission; P_f 0.1)`` or ``P_f 0.1``."""
    if settings.risk_policy in LEDGER_RISK_POLICIES:
        return f'allowance {bound:.4g} (mission; P_f {settings.p_f:g})'
    return f'P_f {settings.p_f:g}'


def account_values(account: Account) -> dict[str, object]:
    """
    Return the parts of a mission allowance, as ``plan_status`` values.

    From outside: ``risk_allowance`` is ``risk_initial`` for a new mission, else
    ``max(min(risk_slack + risk_rest_failure + risk_transfer, risk_cap), 0)``.
    """
    return {'risk_mission': 'continued' if account.continued else 'new',
            'risk_new_mission_reason': account.why, 'risk_initial': account.initial,
            'risk_slack': account.slack, 'risk_rest_failure': account.rest_failure,
            'risk_transfer': account.transfer, 'risk_uncapped': account.uncapped,
            'risk_cap': account.cap}


def plan_status(job: Job, settings: Settings, stage: str, reason: str,
                plan: Plan | None = None, published: bool | None = None,
                account: Account | None = None) -> tuple[str, dict[str, object]]:
    """
    Return the summary and the values of a plan's status at ``stage``.

    ``settings`` are the job's (the node's where it has no request); ``plan``
    is the plan the status reports, ``published`` whether it was published
    (by default: a first or refined plan was); ``account`` the parts of the
    job's mission allowance, if it has one.
    """
    values: dict[str, object] = {
        'stage': stage, 'seq': job.seq, 'trigger': job.triggers[-1][0],
        'published': published if published is not None else (
            plan is not None and stage in ('first', 'refined')),
        'reason': reason, 'error_code': int(job.code), 'error_name': job.code.name,
        'p_f': settings.p_f, 'method_requested': settings.method,
        **job.counts, 'coalesced': len(job.triggers) - 1,
    }
    if job.request is not None:
        budget = job.request.budget
        values.update({'budget_samples': budget.size, 'budget_mean_m': float(budget.mean()),
                       'energy_mean_wh': float(job.request.energy.mean())})
    values['distance_source'] = settings.distance_source
    values['risk_policy'] = settings.risk_policy
    if job.allowance is not None:
        values['risk_allowance'] = job.allowance
        values['bound'] = job.allowance
        values['bound_name'] = bound_name(settings)
        if plan is not None:
            values['risk_unused'] = max(job.allowance - plan.result.failure, 0.0)
    if account is not None:
        values.update(account_values(account))
    if job.layout is not None:
        layout = job.layout
        values['sites_unreachable'] = len(layout.unreachable)
        values['unreachable_sites'] = site_list(layout.unreachable, layout.reasons)
        values['sites_moved'] = site_list([key for key, _ in layout.moved],
                                          dict(layout.moved))
        if layout.notes:
            values['map_notes'] = '; '.join(layout.notes)
    if plan is not None:
        result = plan.result
        values.update({
            'method': plan.method, 'fallback': plan.fallback,
            'expected_reward': result.reward, 'failure_probability': result.failure,
            'failure_method': result.failure_method, 'failure_stderr': result.failure_stderr,
            # Against P_f itself: a mission allowance may be above it.
            'meets_p_f': result.failure <= settings.p_f, 'within_bound': result.meets_pf,
            'sites_planned': len(result.path) - 2,
            'plan_sites': site_list(job.layout.path_keys(result.path)),
            'route_length_m': float(job.layout.path_length(result.path)),
            'planning_time_s': result.runtime,
        })
    if job.preparation is not None:
        values['preparation_s'] = job.preparation
    if job.energy_model is not None:
        values.update(job.energy_model)
    values['latency_s'] = time.monotonic() - job.triggered
    summary = reason
    if values['published'] and stage != 'failed':
        # closed_loop: the plan's failure under the drop rule, not as if followed to its end.
        how = ' under replanning' if values['failure_method'] == 'closed_loop' else ''
        summary = '; '.join(filter(None, [
            f'{stage} plan: {values["sites_planned"]} sites, reward '
            f'{values["expected_reward"]:.3f}, failure {values["failure_probability"]:.4f}'
            f'{how} <= {bound_text(settings, job.allowance)}', reason]))
    return summary, values


def input_status(seq: int, budget_updates: int, reason: str,
                 code: ErrorCode) -> dict[str, object]:
    """Return the values of an ``input`` status: a message refused or partly ignored."""
    return {'stage': 'input', 'seq': seq, 'published': False,
            'budget_updates': budget_updates, 'reason': reason,
            'error_code': int(code), 'error_name': code.name}
