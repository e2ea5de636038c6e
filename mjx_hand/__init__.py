"""mjx_hand: the three-finger hand in MuJoCo MJX (model, IK, rollouts, grasp cost).

Not built yet: the hand model, loading, IK, rollouts and the grasp cost are
tracked as their own issue. This package exists so the distribution layout is
final; it exports nothing.
"""
