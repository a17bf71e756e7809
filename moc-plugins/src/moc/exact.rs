//! Exact float storage for checkpoints: `f32` values travel through JSON as their bit
//! patterns (serde_json may change the last bit of a float on the way back), so a resumed run
//! continues from exactly the numbers it stopped at.

/// `Vec<f32>` as `Vec<u32>` bit patterns.
pub mod f32_bits {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Serialises the bit patterns.
    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        v.iter()
            .map(|x| x.to_bits())
            .collect::<Vec<u32>>()
            .serialize(s)
    }

    /// Reads the bit patterns back.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        Ok(Vec::<u32>::deserialize(d)?
            .into_iter()
            .map(f32::from_bits)
            .collect())
    }
}

/// `Vec<Vec<f32>>` as bit patterns.
pub mod f32_bits_nested {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Serialises the bit patterns.
    pub fn serialize<S: Serializer>(v: &[Vec<f32>], s: S) -> Result<S::Ok, S::Error> {
        v.iter()
            .map(|r| r.iter().map(|x| x.to_bits()).collect::<Vec<u32>>())
            .collect::<Vec<_>>()
            .serialize(s)
    }

    /// Reads the bit patterns back.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<f32>>, D::Error> {
        Ok(Vec::<Vec<u32>>::deserialize(d)?
            .into_iter()
            .map(|r| r.into_iter().map(f32::from_bits).collect())
            .collect())
    }
}
