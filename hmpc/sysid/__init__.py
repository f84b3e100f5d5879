"""System identification: fit the simulator's garment to recorded F/T with CMA-ES.

- `hmpc.sysid.params`: the fitted parameters, their bounds, scales and the unit cube;
- `hmpc.sysid.replay`: recorded trials, their batched open-loop replay, F/T errors;
- `hmpc.sysid.fit`: the CMA-ES loop (``hmpc sysid``), its log, state and outputs;
- `hmpc.sysid.record`: simulated recordings with a hidden garment (``hmpc sysid-record``);
- `hmpc.sysid.convert`: a robot log (CSV/NPZ) to recorded trials (``hmpc sysid-convert``);
- `hmpc.sysid.plots`: the figures.
"""
