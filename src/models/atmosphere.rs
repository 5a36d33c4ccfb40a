//! International Standard Atmosphere, troposphere (eq. 4.39, ICAO Doc 7488/2).

const P0_PA: f64 = 101_325.0;
const T0_K: f64 = 288.15;
const LAPSE_K_PER_M: f64 = 0.0065;
/// g₀ M / (R L) for the ISA troposphere. The dissertation's extraction prints 5.261; the ICAO
/// value is 5.25588 and is used here (the two differ by 0.1 % of the pressure drop).
const EXPONENT: f64 = 5.255_88;

/// ISA static pressure at height `h_m` (treated as geopotential height), Pa.
pub fn isa_pressure(h_m: f64) -> f64 {
    P0_PA * (1.0 - LAPSE_K_PER_M * h_m / T0_K).powf(EXPONENT)
}

/// dp/dh at height `h_m`, Pa/m (negative).
pub fn isa_pressure_gradient(h_m: f64) -> f64 {
    -P0_PA * EXPONENT * LAPSE_K_PER_M / T0_K * (1.0 - LAPSE_K_PER_M * h_m / T0_K).powf(EXPONENT - 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isa_matches_its_table_and_its_gradient() {
        assert!((isa_pressure(0.0) - 101_325.0).abs() < 1e-9);
        // ICAO table: 1000 m → 89 874.6 Pa.
        assert!((isa_pressure(1000.0) - 89_874.6).abs() < 5.0);
        for h in [-100.0, 0.0, 160.0, 210.0, 3000.0] {
            let numeric = (isa_pressure(h + 0.5) - isa_pressure(h - 0.5)) / 1.0;
            assert!((isa_pressure_gradient(h) - numeric).abs() < 1e-6, "{h}");
        }
        // Near the ground 5.8 Pa ≙ about 0.49 m (docs/design.md, "Sensors").
        let metres = 5.8 / -isa_pressure_gradient(160.0);
        assert!((metres - 0.49).abs() < 0.02, "{metres}");
    }
}
