//! Logging facade, after embassy's fmt.rs: defmt on a target, `log` or
//! nothing on the host. Only plain `{}` placeholders with integer arguments
//! are used, which both back ends accept.
#![allow(unused_macros)]

#[cfg(all(feature = "defmt", feature = "log"))]
compile_error!("features `defmt` and `log` are exclusive");

macro_rules! info {
    ($($t:tt)*) => {{
        #[cfg(feature = "defmt")] ::defmt::info!($($t)*);
        #[cfg(feature = "log")] ::log::info!($($t)*);
        #[cfg(not(any(feature = "defmt", feature = "log")))] { let _ = format_args!($($t)*); }
    }};
}

macro_rules! warn {
    ($($t:tt)*) => {{
        #[cfg(feature = "defmt")] ::defmt::warn!($($t)*);
        #[cfg(feature = "log")] ::log::warn!($($t)*);
        #[cfg(not(any(feature = "defmt", feature = "log")))] { let _ = format_args!($($t)*); }
    }};
}
