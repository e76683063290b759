//! `Deserialize` for config fields added after weights were shipped: a config saved before the
//! field existed has no such key and must read as the behaviour it was trained with, so that
//! its weights still load.
//!
//! Why `Option`: serde hands a missing struct field to the field type's `Deserialize` through
//! `deserialize_option` as `None` (burn's `Config` derive ignores `#[serde(default)]`), so each
//! impl reads an `Option` and puts the old behaviour in for `None`.

/// For a newtype `$field($inner)`: a missing key reads as `$field($absent)`.
macro_rules! absent_field_reads_as {
    ($field:ident($inner:ty) = $absent:expr) => {
        impl<'de> serde::Deserialize<'de> for $field {
            fn deserialize<D: serde::Deserializer<'de>>(
                deserializer: D,
            ) -> std::result::Result<Self, D::Error> {
                Ok(Self(
                    <Option<$inner> as serde::Deserialize>::deserialize(deserializer)?
                        .unwrap_or($absent),
                ))
            }
        }
    };
}

/// For a field-less enum serialised in snake case: a missing key reads as `$absent`.
macro_rules! absent_variant_reads_as {
    ($kind:ident { $($variant:ident),+ } = $absent:ident) => {
        impl<'de> serde::Deserialize<'de> for $kind {
            fn deserialize<D: serde::Deserializer<'de>>(
                deserializer: D,
            ) -> std::result::Result<Self, D::Error> {
                #[derive(serde::Deserialize)]
                #[serde(rename_all = "snake_case")]
                enum Named {
                    $($variant),+
                }
                Ok(match <Option<Named> as serde::Deserialize>::deserialize(deserializer)? {
                    $(Some(Named::$variant) => Self::$variant,)+
                    None => Self::$absent,
                })
            }
        }
    };
}

pub(crate) use {absent_field_reads_as, absent_variant_reads_as};
