//! Links the runtime udev library on Linux, where gilrs (through
//! libudev-sys) needs it but the pkg-config shim in assets/pkgconfig gives
//! no flags: a fresh machine has libudev.so.1 but not libudev-dev.
fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        println!("cargo:rustc-link-lib=dylib:+verbatim=libudev.so.1");
    }
}
