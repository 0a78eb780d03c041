//! The Pico's own USB port as its host link: a CDC-ACM serial port
//! (usb-device, usbd-serial), so Pico 0 plugged into the PC is the chain's
//! serial port and needs no USB-serial adapter.
//!
//! It is the host link only while a program on the PC holds the port open
//! (DTR set, as every serial-port open does): until then, and on every Pico
//! whose USB only powers it, UART0 is. Bytes from it go into the same queue
//! as UART0's, and the upstream transmit queue empties into it instead of
//! UART0 ([`is_open`]), so the node never knows which one carries its host.

use crate::hal::usb::UsbBus;
use core::cell::RefCell;
use core::sync::atomic::{AtomicBool, Ordering};
use critical_section::Mutex;
use firmware::irq_link::RxQueue;
use usb_device::class_prelude::UsbBusAllocator;
use usb_device::device::{StringDescriptors, UsbDevice, UsbDeviceBuilder, UsbDeviceState, UsbVidPid};
use usbd_serial::SerialPort;

/// Raspberry Pi's vendor id and the Pico SDK's CDC product id: what the PC's
/// CDC-ACM driver already knows a Pico's serial port by.
const VID_PID: UsbVidPid = UsbVidPid(0x2e8a, 0x000a);

struct Usb {
    device: UsbDevice<'static, UsbBus>,
    serial: SerialPort<'static, UsbBus>,
}

static USB: Mutex<RefCell<Option<Usb>>> = Mutex::new(RefCell::new(None));
static OPEN: AtomicBool = AtomicBool::new(false);
/// The queue was full when the host had more: fetch it once there is room.
static HELD: AtomicBool = AtomicBool::new(false);

/// From main, before USBCTRL_IRQ is unmasked: brings the port up on `bus`.
pub fn start(bus: UsbBus) {
    let Some(alloc) = cortex_m::singleton!(: UsbBusAllocator<UsbBus> = UsbBusAllocator::new(bus)) else {
        return;
    };
    let alloc: &'static UsbBusAllocator<UsbBus> = alloc;
    let serial = SerialPort::new(alloc);
    let strings = StringDescriptors::default()
        .manufacturer("raychain")
        .product("raychain node")
        .serial_number(crate::BOARD);
    // EP0 at full speed's largest packet, as the Pico SDK has it: descriptors
    // then come in one packet each (rp2040js's CDC host takes no other).
    let builder = UsbDeviceBuilder::new(alloc, VID_PID)
        .strings(&[strings])
        .and_then(|b| b.max_packet_size_0(64));
    let Ok(builder) = builder else {
        return;
    };
    let device = builder.device_class(usbd_serial::USB_CLASS_CDC).build();
    critical_section::with(|cs| {
        USB.borrow_ref_mut(cs).replace(Usb { device, serial });
    });
}

/// Whether the PC holds the port open: then it, not UART0, is the host link.
pub fn is_open() -> bool {
    OPEN.load(Ordering::Relaxed)
}

/// From USBCTRL_IRQ: services the bus and moves what the host sent into
/// `queue` while it has room. What does not fit stays with the host, which
/// USB makes wait (NAK) rather than lose, until [`is_held`] brings it in.
pub fn on_interrupt<const N: usize>(queue: &RxQueue<N>) {
    critical_section::with(|cs| {
        let mut usb = USB.borrow_ref_mut(cs);
        let Some(Usb { device, serial }) = usb.as_mut() else {
            return;
        };
        device.poll(&mut [serial]);
        OPEN.store(
            device.state() == UsbDeviceState::Configured && serial.dtr(),
            Ordering::Relaxed,
        );
        let held = queue.fill_while_room(|buf| serial.read(buf).unwrap_or(0));
        HELD.store(held, Ordering::Relaxed);
    });
}

/// Whether bytes wait on the host because the queue was full: then call
/// [`on_interrupt`] again (from SysTick) once the node has read some. The
/// USB controller will not interrupt again for them.
pub fn is_held() -> bool {
    HELD.load(Ordering::Relaxed)
}

/// What the port's transmit buffer took of `bytes`.
pub fn write(bytes: &[u8]) -> usize {
    critical_section::with(|cs| match USB.borrow_ref_mut(cs).as_mut() {
        Some(usb) => usb.serial.write(bytes).unwrap_or(0),
        None => 0,
    })
}
