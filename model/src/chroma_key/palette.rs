//! Key colours that can share a dome. Each person's headset light gives the cloth its own
//! colour in their camera, and their keyer removes everything within `similarity + softness`
//! of that colour's normalised chroma ([`super::matte::pixel_alpha`]). Two people whose key
//! colours lie within that reach of each other would each key out the cloth the other's light
//! colours, so a session admits a key colour only when it is out of reach of everyone else's,
//! and suggests the nearest colour of its palette that is.

use mrdome_protocol::KeyColor;

use super::matte::normalised_chroma;
use super::params::{KeyParams, Keyer};

/// The palette a session suggests from unless it has its own: six hues 60 degrees apart on the
/// chroma hexagon, bright enough to key, each out of reach of the others with the default key
/// settings (a test holds this).
pub const DEFAULT_PALETTE: [KeyColor; 6] = [
    KeyColor::new(0, 200, 60),
    KeyColor::new(210, 0, 190),
    KeyColor::new(0, 80, 255),
    KeyColor::new(255, 120, 0),
    KeyColor::new(0, 200, 220),
    KeyColor::new(230, 210, 0),
];

/// How far apart two key colours are: the distance between their normalised chromas, the
/// quantity the keyer thresholds.
pub fn key_distance(a: KeyColor, b: KeyColor) -> f64 {
    let [qa, qb] = [a, b].map(|c| normalised_chroma(c.0.map(|v| f64::from(v) / 255.0)));
    (qa[0] - qb[0]).hypot(qa[1] - qb[1])
}

/// Whether `keyer` would key (even partly) cloth of `other`'s colour, or a keyer of `other`
/// with the same settings would key cloth of `keyer`'s: the reach is the larger
/// `similarity + softness` of the two settings.
pub fn within_reach(a: KeyColor, a_params: &KeyParams, b: KeyColor, b_params: &KeyParams) -> bool {
    let reach =
        (a_params.similarity + a_params.softness).max(b_params.similarity + b_params.softness);
    key_distance(a, b) < reach
}

/// The colour of `palette` nearest to `wanted` that can be keyed with `params` and is out of
/// reach of every colour in `taken`; `None` when every palette colour is taken.
pub fn nearest_free(
    wanted: KeyColor,
    params: &KeyParams,
    palette: &[KeyColor],
    taken: &[(KeyColor, KeyParams)],
) -> Option<KeyColor> {
    palette
        .iter()
        .copied()
        .filter(|c| Keyer::new(*c, *params).is_ok())
        .filter(|c| !taken.iter().any(|(t, p)| within_reach(*c, params, *t, p)))
        .min_by(|a, b| key_distance(*a, wanted).total_cmp(&key_distance(*b, wanted)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_palette_keys_and_its_colours_are_out_of_each_others_reach() {
        let params = KeyParams::default();
        for (i, a) in DEFAULT_PALETTE.iter().enumerate() {
            Keyer::new(*a, params).expect("every palette colour can be keyed");
            for b in &DEFAULT_PALETTE[i + 1..] {
                assert!(
                    !within_reach(*a, &params, *b, &params),
                    "{a} and {b} are {:.3} apart, within {:.3}",
                    key_distance(*a, *b),
                    params.similarity + params.softness
                );
            }
        }
    }

    #[test]
    fn a_colour_is_within_reach_of_itself_and_its_near_shades_only() {
        let params = KeyParams::default();
        let green = KeyColor::new(0, 200, 60);
        assert!(within_reach(green, &params, green, &params));
        // The same hue darker is the same normalised chroma, nearly: the keyer cannot tell.
        assert!(within_reach(
            green,
            &params,
            KeyColor::new(0, 150, 45),
            &params
        ));
        assert!(within_reach(
            green,
            &params,
            KeyColor::new(20, 210, 80),
            &params
        ));
        assert!(!within_reach(
            green,
            &params,
            KeyColor::new(210, 0, 190),
            &params
        ));
        // A wider key on either side widens the reach.
        // Green and cyan are 0.70 apart: out of the default reach (0.34), within a 0.72 one.
        let wide = KeyParams {
            similarity: 0.6,
            ..params
        };
        let cyan = KeyColor::new(0, 200, 220);
        assert!(!within_reach(green, &params, cyan, &params));
        assert!(within_reach(green, &wide, cyan, &params));
        assert!(within_reach(green, &params, cyan, &wide));
    }

    #[test]
    fn nearest_free_skips_taken_colours_and_says_when_none_is_left() {
        let params = KeyParams::default();
        let green = KeyColor::new(0, 200, 60);
        let near_green = KeyColor::new(20, 210, 80);
        // Nothing taken: the palette's green is nearest to a green.
        assert_eq!(
            nearest_free(near_green, &params, &DEFAULT_PALETTE, &[]),
            Some(green)
        );
        // Green taken: the next nearest free colour, never green or one in its reach.
        let taken = [(green, params)];
        let free = nearest_free(near_green, &params, &DEFAULT_PALETTE, &taken).expect("free");
        assert!(!within_reach(free, &params, green, &params));
        let by_distance = DEFAULT_PALETTE
            .iter()
            .filter(|c| **c != green)
            .min_by(|a, b| key_distance(**a, near_green).total_cmp(&key_distance(**b, near_green)));
        assert_eq!(Some(&free), by_distance);
        // Every colour taken: none.
        let all: Vec<_> = DEFAULT_PALETTE.iter().map(|c| (*c, params)).collect();
        assert_eq!(nearest_free(green, &params, &DEFAULT_PALETTE, &all), None);
        // A palette colour the settings cannot key is never suggested.
        let grey = KeyColor::new(128, 128, 128);
        assert_eq!(nearest_free(grey, &params, &[grey], &[]), None);
    }
}
