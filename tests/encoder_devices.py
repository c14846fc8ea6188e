"""The pair of raw-frame wheel encoders several tests drive: a quadrature node and a Gray-code
node on an in-process virtual CAN bus, 100 frames a second each (``[[device]]`` tables)."""

LEFT = {"name": "left", "kind": "can_encoder", "interface": "virtual", "can_id": 0x181,
        "code": "quadrature", "lines_per_rev": 1024, "counter_bits": 16, "wheel": "left",
        "joint": "left_wheel", "twin": True, "period_s": 0.01}
RIGHT = {"name": "right", "kind": "can_encoder", "interface": "virtual", "can_id": 0x182,
         "code": "gray", "wheel": "right", "joint": "right_wheel", "twin": True,
         "period_s": 0.01}
