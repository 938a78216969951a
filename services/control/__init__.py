"""Closed-loop visual servoing: a PD/PBVS core on joint estimates (``pd.py``), the map between the learned
model's joints and the mechanism's command joints (``joint_map.py``) and the servo over the bus (``servo.py``)."""
