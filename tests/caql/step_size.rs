//! caql's own power for the visits step size: close to the exact one, and the same bits in
//! its vector and scalar forms.

use caql::backend::power::{neg_pow, visits_alphas};

#[test]
fn close_to_the_exact_power() {
    let mut worst = 0.0f64;
    for power in [0.501f32, 0.6, 0.75, 0.9, 1.0] {
        let mut x = 1.0f32;
        while x < 1e9 {
            let exact = (x as f64).powf(-(power as f64));
            let err = ((neg_pow(x, power) as f64 - exact) / exact).abs();
            worst = worst.max(err);
            x = x * 1.0007 + 1e-4;
        }
    }
    assert!(worst < 2e-6, "worst relative error {worst}");
}

#[test]
fn one_at_one_and_small_far_out() {
    assert_eq!(neg_pow(1.0, 0.6), 1.0);
    let far = neg_pow(f32::MAX, 1.0);
    assert!(far > 0.0 && far < 1e-37, "{far}");
}

#[test]
fn vector_and_scalar_agree_bit_for_bit() {
    let counts: Vec<f32> = (0..1000).map(|i| (i as f32).powf(1.7) * 0.013).collect();
    let mut batch = counts.clone();
    visits_alphas(&mut batch, 0.5, 10.0, 0.6);
    for (n, a) in counts.iter().zip(&batch) {
        assert_eq!(a.to_bits(), (0.5 * neg_pow(1.0 + n / 10.0, 0.6)).to_bits());
    }
}
