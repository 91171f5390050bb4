"""arfm.rewards: the paper's 13 dense reward components and the dataset labeller (docs/rewards.md, docs/algorithm.md).

- :mod:`arfm.rewards.config`        RewardConfig, SegmentationConfig, LabelConfig
- :mod:`arfm.rewards.components`    the component table (names, weights, inputs) and formulas
- :mod:`arfm.rewards.segmentation`  sub-goal key frames: gripper changes, pauses, the last frame
- :mod:`arfm.rewards.episode`       all components of one episode from its arrays
- :mod:`arfm.rewards.presets`       the default preset's mechanisms, its dataset-wide steps included
- :mod:`arfm.rewards.inputs`        which keys feed which component; one episode's labels (workers)
- :mod:`arfm.rewards.labeller`      ``label_dataset``: a LeRobotDataset -> ``arfm_labels.parquet``
- :mod:`arfm.rewards.compute`       every frame's labels: episodes in parallel, reward, G_t, R*
- :mod:`arfm.rewards.summary`       the record beside the labels (``arfm_labels.json``)
- :mod:`arfm.rewards.outputs`       the files a labelling run writes, atomically
- :mod:`arfm.rewards.profiles`      the collector's records; returns vs corruption-profile ranking
- :mod:`arfm.rewards.plots`         PNG plots of a labelling run
- :mod:`arfm.rewards.cli`           the ``arfm label`` command

Nothing is imported here, so that the command line builds without the image libraries.
"""
