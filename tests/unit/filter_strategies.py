"""Hypothesis strategies shared by the orientation-filter property tests (Madgwick modes, tilt EKF)."""
from hypothesis import strategies as st

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
vec3 = st.tuples(finite, finite, finite)
# (Δt s, gyro rad/s, accelerometer): Δt ≤ 0 and gaps over max_gap_s included
steps = st.lists(st.tuples(st.floats(min_value=-0.05, max_value=0.3), vec3, vec3), min_size=1, max_size=40)
