//! What surfaces look like to the sensor: effective IR reflectance at the projector's
//! wavelength (about 830 nm) of people, furniture and rooms.
//!
//! This module owns the materials that sensor model rev 2's dark-surface dropout reads
//! (`super::sensor`): a person's [`Look`] (hair, skin, upper and lower clothing, sleeves,
//! shoes), and seeded draws of looks and of room and furniture reflectances. Values are
//! *effective* reflectances, 0-1, of the structured-light return: black hair scatters the dots
//! inside its volume and returns little of a sharp pattern, so it sits far below its visible
//! albedo; skin reflects 40-60 % in the near infrared whatever its visible tone; dyed fabrics
//! range from carbon-black (a few percent) to pale (80 %). Draws are log-uniform where the
//! range spans a decade or more, so dark and light materials are both common.
//!
//! Reflectance 1 (white) is the neutral value: an undressed scene is white everywhere and the
//! sensor then loses readings only to distance and incidence, as with [`super::sensor::Sensor::apply`].

use rand::Rng;

/// A person's materials.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Look {
    /// Scalp hair.
    pub hair: f32,
    /// Face, neck and hands (and forearms with short sleeves).
    pub skin: f32,
    /// Upper clothing: chest, abdomen, shoulders, arms.
    pub top: f32,
    /// Lower clothing: pelvis and legs.
    pub bottom: f32,
    /// Shoes.
    pub shoes: f32,
    /// Whether the forearms are bare (skin) rather than sleeved (top).
    pub short_sleeves: bool,
}

impl Look {
    /// Everything white: the neutral look of undressed scenes.
    pub const WHITE: Look = Look {
        hair: 1.0,
        skin: 1.0,
        top: 1.0,
        bottom: 1.0,
        shoes: 1.0,
        short_sleeves: false,
    };

    /// A random person: mostly dark hair (black and dark brown are the commonest colours),
    /// clothes from black to pale, shoes mostly dark.
    pub fn random<R: Rng>(rng: &mut R) -> Self {
        Self {
            hair: skewed_log(rng, 0.005, 0.45, 2.0),
            skin: rng.random_range(0.35..0.6),
            top: skewed_log(rng, 0.04, 0.8, 1.0),
            bottom: skewed_log(rng, 0.04, 0.8, 1.0),
            shoes: skewed_log(rng, 0.03, 0.5, 1.0),
            short_sleeves: rng.random_bool(0.3),
        }
    }
}

/// `lo (hi / lo)^(u^power)` for uniform `u`: log-uniform for power 1, more mass near `lo` for
/// larger powers.
fn skewed_log<R: Rng>(rng: &mut R, lo: f32, hi: f32, power: f32) -> f32 {
    let u: f32 = rng.random_range(0.0..1.0);
    lo * (hi / lo).powf(u.powf(power))
}

/// A floor: carpet, vinyl or wood, dark to light.
pub fn random_floor<R: Rng>(rng: &mut R) -> f32 {
    skewed_log(rng, 0.1, 0.7, 1.0)
}

/// A painted wall or ceiling.
pub fn random_wall<R: Rng>(rng: &mut R) -> f32 {
    rng.random_range(0.5..0.85)
}

/// A piece of furniture (shelf, chair, cart: dark wood and black plastic to white laminate).
pub fn random_furniture<R: Rng>(rng: &mut R) -> f32 {
    skewed_log(rng, 0.08, 0.8, 1.0)
}

/// A bed as seen from above or the side: mostly its linen.
pub fn random_bed<R: Rng>(rng: &mut R) -> f32 {
    rng.random_range(0.35..0.85)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn looks_are_in_range_and_seeded() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let looks: Vec<Look> = (0..500).map(|_| Look::random(&mut rng)).collect();
        for l in &looks {
            for v in [l.hair, l.skin, l.top, l.bottom, l.shoes] {
                assert!((0.0..=1.0).contains(&v), "{l:?}");
            }
        }
        // Most hair is dark: the median effective reflectance is below 0.05.
        let mut hair: Vec<f32> = looks.iter().map(|l| l.hair).collect();
        hair.sort_by(f32::total_cmp);
        assert!(
            hair[250] < 0.05 && hair[450] > 0.1,
            "{} {}",
            hair[250],
            hair[450]
        );
        let mut again = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(Look::random(&mut again), looks[0]);
    }
}
