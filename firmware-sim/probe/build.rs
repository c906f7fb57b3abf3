fn main() {
    // Only the binary gets these: no crt, no libc, a static executable entered at `_start`.
    println!("cargo:rustc-link-arg-bins=-nostartfiles");
    println!("cargo:rustc-link-arg-bins=-nostdlib");
    println!("cargo:rustc-link-arg-bins=-static");
}
