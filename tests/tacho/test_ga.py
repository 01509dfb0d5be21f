import numpy as np

from engine.tacho import ga


def _rastrigin_shifted(opt):
    def f(X):
        d = X - opt
        return (d**2).sum(axis=1) + 0.5 * (1 - np.cos(2 * np.pi * d)).sum(axis=1)
    return f


def test_ga_recovers_a_known_optimum():
    opt = np.array([1.3, -2.2, 0.7, 3.1])
    lo, hi = np.full(4, -5.0), np.full(4, 5.0)

    def bowl(X):  # a smooth bowl with a ripple: one global optimum
        d = X - opt
        return np.sqrt((d**2).sum(axis=1)) + 0.05 * (1 - np.cos(4 * np.pi * d)).sum(axis=1)

    for seed in range(3):
        # the paper's shrinking mutation settles within a few % of the box ...
        res = ga.minimize(bowl, lo, hi, np.random.default_rng(seed), ga.PAPER_GA)
        assert np.abs(res.x - opt).max() < 0.6
        # ... and the local refiner takes it to the optimum
        x, _, _ = ga.refine(bowl, res.x, np.full(4, 0.3), lo, hi, iterations=12, shrink=0.6)
        assert np.abs(x - opt).max() < 0.02
    assert res.n_evals == 100 + 40 * 95


def test_ga_is_reproducible_for_a_seed():
    f = _rastrigin_shifted(np.zeros(3))
    a = ga.minimize(f, -np.ones(3), np.ones(3), np.random.default_rng(5), ga.GAConfig(30, generations=10))
    b = ga.minimize(f, -np.ones(3), np.ones(3), np.random.default_rng(5), ga.GAConfig(30, generations=10))
    c = ga.minimize(f, -np.ones(3), np.ones(3), np.random.default_rng(6), ga.GAConfig(30, generations=10))
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)


def test_refine_goes_below_the_step_grid():
    opt = np.array([0.123, -0.456])

    def f(X):
        return ((X - opt) ** 2 * np.array([1.0, 3.0])).sum(axis=1)

    x, cost, _ = ga.refine(f, np.zeros(2), np.array([0.5, 0.5]), iterations=3)
    assert np.abs(x - opt).max() < 1e-6


def test_elitism_never_loses_the_best():
    f = _rastrigin_shifted(np.zeros(2))
    res = ga.minimize(f, -np.ones(2) * 3, np.ones(2) * 3, np.random.default_rng(1), ga.GAConfig(20, generations=15))
    assert all(b2 <= b1 + 1e-12 for b1, b2 in zip(res.best_per_generation, res.best_per_generation[1:]))
