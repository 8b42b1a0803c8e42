"""Campaigns: many missions (or trainings) from one document, spread over a Ray cluster, stored as they land.

- :mod:`~gcs.campaign.document`: the campaign document and the tasks it expands to;
- :mod:`~gcs.campaign.tasks`: one task, flown or trained where a worker runs it;
- :mod:`~gcs.campaign.engine`: Ray (a local instance, or a cluster), or this machine's processes without Ray;
- :mod:`~gcs.campaign.results`: the SQLite table every result lands in, which a rerun resumes from;
- :mod:`~gcs.campaign.report`: pass rates, Table 6 statistics with confidence intervals, plots, worst missions;
- :mod:`~gcs.campaign.cli`: ``gcs campaign``.
"""
