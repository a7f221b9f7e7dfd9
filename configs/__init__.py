"""warpick's training configurations (``warpick-train fit --config FILE``), installed as
``warpick.configs``: ``cpu-small.yaml`` (the network for a 2-core CPU), ``paper.yaml`` (the paper's
sizes) and ``demo.yaml`` (``make demo``'s run). :func:`warpick.train.training_config` reads them.
"""
