# Boot sector for the x86-vnni board profile (Bochs, BIOS boot from the first hard disk).
# Loads 1024 sectors (512 KiB) from LBA 1 to 0x10000 with int 13h AH=42h, builds identity page
# tables for the first 1 GiB (2 MiB pages), enters long mode, enables x87/SSE/AVX/AVX-512 state
# (CR0, CR4.OSFXSR/OSXMMEXCPT/OSXSAVE, XCR0 = 0xE7) and jumps to the program at 0x10000 with the
# stack at 8 MiB. Assembled with GNU as: gcc -c boot.S; ld -Ttext 0x7c00 --oformat binary.
    .code16
    .globl _boot
_boot:
    cli
    xor %ax, %ax
    mov %ax, %ds
    mov %ax, %es
    mov %ax, %ss
    mov $0x7c00, %sp
    mov %dl, drive
    # 16 reads of 64 sectors into 0x1000:0, 0x1800:0, ...
    mov $16, %bp
load:
    mov $dap, %si
    mov drive, %dl
    mov $0x42, %ah
    int $0x13
    jc fail
    addw $0x800, dap_seg
    addl $64, dap_lba
    dec %bp
    jnz load
    # Page tables: PML4 at 0x1000, PDPT at 0x2000, PD at 0x3000 (512 x 2 MiB).
    mov $0x1000, %di
    mov $0x1800, %cx
    xor %ax, %ax
    rep stosw
    movl $0x2003, 0x1000
    movl $0x3003, 0x2000
    mov $0x3000, %di
    mov $0x83, %eax
    mov $512, %cx
1:  movl %eax, (%di)
    movl $0, 4(%di)
    add $0x200000, %eax
    add $8, %di
    loop 1b
    lgdt gdtr
    mov $0x1000, %eax
    mov %eax, %cr3
    mov %cr4, %eax
    or $0x20, %eax                  # PAE
    mov %eax, %cr4
    mov $0xC0000080, %ecx           # EFER.LME
    rdmsr
    or $0x100, %eax
    wrmsr
    mov %cr0, %eax
    or $0x80000001, %eax            # PG | PE
    mov %eax, %cr0
    ljmpl $0x08, $long_mode
fail:
    mov $0xe9, %dx
    mov $'!', %al
    out %al, %dx
    hlt
    .code64
long_mode:
    mov $0x10, %ax
    mov %ax, %ds
    mov %ax, %es
    mov %ax, %ss
    mov $0x800000, %rsp
    mov %cr0, %rax
    and $~4, %rax                   # no x87 emulation
    or $2, %rax                     # monitor coprocessor
    mov %rax, %cr0
    mov %cr4, %rax
    or $(1 << 9 | 1 << 10 | 1 << 18), %rax
    mov %rax, %cr4
    xor %ecx, %ecx
    mov $0xE7, %eax                 # x87, SSE, AVX, opmask, ZMM_Hi256, Hi16_ZMM
    xor %edx, %edx
    xsetbv
    mov $0x10000, %rax
    call *%rax
    hlt
    .p2align 3
gdt:
    .quad 0
    .quad 0x00209A0000000000        # 64-bit code
    .quad 0x0000920000000000        # data
gdtr:
    .word 23
    .long gdt
dap:
    .byte 16, 0
    .word 64
    .word 0
dap_seg:
    .word 0x1000
dap_lba:
    .long 1, 0
drive:
    .byte 0x80
    .org 510
    .word 0xaa55
